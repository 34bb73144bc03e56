"""Image post-processing on rendered frames (morphological antialiasing)."""
