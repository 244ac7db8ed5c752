"""Edge runtime: frames -> 1X peaks -> extended Kalman filter -> imbalance estimate.

Runs on the edge device with numpy, onnxruntime, pyserial and python-can only (never torch,
scipy or ROSS: tests/test_edge_isolation.py checks). It reads nothing from offline_tools;
the exported bundle is its only input from the workstation. The data path itself arrives
with the edge-runtime issue; today this package holds only that contract.
"""

__all__: list[str] = []
