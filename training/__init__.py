"""Training of the project's object detector on simulator renders (torch; training only).

``python -m training --help`` lists the commands: ``render-data``,
``train-detector`` (reproduces the shipped model), ``eval-detector``. Importing this
package does not import torch; its submodules ``model``, ``loss``, ``train`` and
``export`` do.
"""
