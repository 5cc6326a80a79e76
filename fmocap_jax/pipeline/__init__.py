"""The motion-capture pipeline (paper section 4.1): frames in, per-track whole-body motion out."""
