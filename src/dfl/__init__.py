"""dfl: peer-to-peer federated training of steering models across silos.

Each silo is one OS process started by ``torchrun``; silos train on their own
frames and average parameters with their in-neighbours in an overlay graph
(DPASGD), over gloo point-to-point messages delayed by an emulated wide-area
link layer.
"""

__version__ = "0.1.0"
