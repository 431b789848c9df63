"""drive-irl: learning a driving style from human demonstrations (Rosbach et al., IROS 2019).

Subpackages, lowest layer first (each imports only from the layers below it):

- ``drive_irl`` itself: ``errors``, ``layout`` (every array layout: features, map channels, labels, stop lines,
  the packed upload) and ``config`` (typed, validated TOML configuration);
- ``world``: the road world in NumPy (scenarios, odometry, feature maps, generators, the synthetic driver,
  CommonRoad import, the vehicle model); no Warp;
- ``rewards``: reward models (a situational model's network, its file, the weights of a drive's cycles); no Warp;
- ``kernels``: Warp kernels and functions only;
- ``planner_warp``: the planner (buffers, launches, CUDA graphs), its NumPy reference, closed-loop MPC;
- ``irl``: replay buffers, path-integral MaxEnt IRL (linear and situational), training, evaluation, diagnosis;
- ``viz``: videos of runs, Rerun recordings, HTML reports;
- ``experiments``: the demo, planted weights, NGSIM train / test;
- ``benchmarks``: ``drive-irl bench``;
- ``cli``: the Typer command line.
"""

from pathlib import Path as _Path

__version__ = "0.2.0"

# A wheel installs the subpackages inside this folder. In a source checkout they are the repository's top-level
# folders (the design's layout), so that folder is searched too: ``PYTHONPATH=<checkout>`` works without an install.
_here = _Path(__file__).resolve().parent
if not (_here / "planner_warp").is_dir():
    __path__.append(str(_here.parent))  # noqa: F821 (a package's __path__)
