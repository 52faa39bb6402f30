"""evidence: certification evidence for a vision-based runway keypoint network.

The package is split in three layers that never import upward:

* numerics (``evidence.sparse``, ``evidence.analysis``, ...): arrays in, arrays out;
* runners (``evidence.runners``): load stage outputs, call numerics, emit evidence items;
* presentation (``evidence.render``, ``evidence.assurance.gate``, ``evidence.cli``).
"""

__version__ = "0.1.0"
