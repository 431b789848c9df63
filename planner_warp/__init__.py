"""The Warp planner: buffers allocated once, the planning cycle as launches (a CUDA graph on CUDA), its NumPy
reference and closed-loop MPC. Kernels live in ``drive_irl.kernels``; the road world in ``drive_irl.world``."""
