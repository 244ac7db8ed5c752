"""Edge runtime: sensor frames -> 1X vectors -> adaptive Schmidt-Kalman EKF -> imbalance estimate.

Runs on the edge device with numpy, onnxruntime, pyserial, python-can and firmware_protocol
only (never torch, scipy or ROSS: tests/test_edge_isolation.py checks). It reads nothing from
offline_tools; the exported bundle is its only input from the workstation. The command is
``edge-diag`` (``edge_runtime.cli``); the stages and their modules are described in docs/edge.md.
"""

__all__: list[str] = []
