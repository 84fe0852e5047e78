"""PIFu/PIFuHD-style single-image digitization (pixel-aligned implicit functions).

Not implemented yet: the model, training and `recon digitize` land in issue 5.
"""
