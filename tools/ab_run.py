"""What the A/B tools share: one variant (a checkout's directory) runs a script in a process of its own, with that
checkout and Warp's site folder (WARP_SITE, where set) on its path; its last line of output is a JSON object."""

import json
import os
import subprocess
import sys
from pathlib import Path


def run_variant(variant: str, code: str, args: list[str]) -> dict:
    """The JSON object the last output line of ``python -c code args...`` printed in ``variant``'s checkout; exits
    with the variant named where the script fails."""
    root = str(Path(variant).resolve())
    paths = [root, os.environ.get("WARP_SITE", "")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in paths if p)}
    p = subprocess.run([sys.executable, "-c", code, *args], cwd=root, env=env, capture_output=True, text=True)
    if p.returncode:
        print(p.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"{variant}: exit {p.returncode}")
    return json.loads(p.stdout.strip().splitlines()[-1])
