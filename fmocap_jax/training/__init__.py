"""Training the hand and body modules (issue 6): data augmentation, and later losses, loaders and metrics."""
