"""onmodel: keeps facial expressions on-model.

The shared core lives here (the blendshape schema, the wire protocol, errors, paths); the folders beside it are
installed as ``onmodel.projector``, ``onmodel.daemon``, ``onmodel.drivers``, ``onmodel.viewer`` and ``onmodel.refine``.
"""

__version__ = "0.1.0"
