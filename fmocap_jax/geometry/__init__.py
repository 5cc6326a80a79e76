"""Shared geometry, used by every part of the paper: rotations (`rotation`), the weak-perspective cameras of
the body and hand crops (`camera`, paper sections 3.2-3.4) and a z-buffered numpy rasteriser (`render`)."""
