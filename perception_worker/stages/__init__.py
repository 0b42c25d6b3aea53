"""The perception stages, one module per classifier of the perception vocabulary:
``detect`` (``detector(<cls>)``), ``denoise``, ``bbox``, ``color`` and ``pose``."""
