"""Neural Body-style sparse multi-view video reconstruction.

Not implemented yet: structured latent codes, sparse convolution and volume rendering
land in a later issue.
"""
