"""Aircraft: the vectorised Stevens & Lewis F-16 (source), its parameters and trim.

``reference`` is the plain scalar book model; ``f16`` the compiled batched kernels; ``source`` the batch
simulator interface; ``trim`` the batched trim.
"""
