"""Training's likelihood sums on a GPU: a padded cycle set (irl/train.py CycleSet) uploaded once, the per-cycle
statistics of any run of its cycles from one launch of kernels/likelihood.py, and the kernel's lanes combined on
the host in a fixed order (float64), so a training run gives the same weights every time on one device. The
same statistics as irl/maxent.py up to float32 rounding (tests/test_irl.py compares them on the CPU backend)."""

from __future__ import annotations

import numpy as np
import warp as wp

from drive_irl.kernels.layout import vecK
from drive_irl.kernels.likelihood import LANES, lane_sums
from drive_irl.planner_warp.warp_init import init_warp


class DeviceCycles:
    """A cycle set on ``device`` with its demonstrations' feature sums on the host."""

    def __init__(self, cs, device: str):
        if cs.padded is None:
            raise ValueError("a cycle set without padded blocks (cycles too unlike in size) trains on the host")
        init_warp()
        self.device = wp.get_device(device)
        self.n = cs.n
        k = cs.features.shape[1]
        d_starts = np.searchsorted(cs.demo_cycle, np.arange(cs.n))
        self.m = np.diff(np.append(d_starts, len(cs.demo_cycle))).astype(np.float64)
        """demonstrations of each cycle"""
        demo = cs.features[cs.demo_rows].astype(np.float64)
        self.f_demo = np.add.reduceat(demo, d_starts, axis=0) if cs.n else np.zeros((0, k))
        """(C, K) the sum of each cycle's demonstrations' features"""
        dev = self.device
        self.feats = wp.array(np.ascontiguousarray(cs.padded, dtype=np.float32), dtype=wp.float32, device=dev)
        self.dist = wp.array(cs.padded_distance.astype(np.float32), dtype=wp.float32, device=dev)
        self.counts = wp.array(cs.counts.astype(np.int32), dtype=wp.int32, device=dev)
        self.theta = wp.zeros(k, dtype=wp.float32, device=dev)
        rows = max(cs.n, 1)
        self.top = wp.zeros((rows, LANES), dtype=wp.float32, device=dev)
        self.sums = wp.zeros((rows, LANES), dtype=wp.vec3, device=dev)
        self.ef = wp.zeros((rows, LANES), dtype=vecK, device=dev)
        self.ef2 = wp.zeros_like(self.ef)

    def _lanes(self, theta: np.ndarray, c0: int, c1: int) -> tuple[np.ndarray, ...]:
        b = c1 - c0
        self.theta.assign(np.asarray(theta, dtype=np.float32))
        wp.launch(
            lane_sums,
            dim=(b, LANES),
            inputs=[self.feats, self.dist, self.counts, self.theta, int(c0)],
            outputs=[self.top, self.sums, self.ef, self.ef2],
            device=self.device,
        )
        top = self.top[:b].numpy().astype(np.float64)
        w = np.exp(top - top.max(axis=1, keepdims=True))  # each lane's share, relative to the cycle's largest logit
        s = self.sums[:b].numpy().astype(np.float64)
        z = (w * s[..., 0]).sum(axis=1)
        return top.max(axis=1), w, s, z

    @staticmethod
    def _mean(lanes: wp.array, w: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(B, K) the expectation over each cycle's policies of what ``lanes`` summed per lane."""
        return np.einsum("cl,clk->ck", w, lanes[: len(z)].numpy().astype(np.float64)) / z[:, None]

    def stats(self, theta: np.ndarray, c0: int, c1: int, metrics: bool = True) -> dict[str, np.ndarray]:
        """maxent.cycle_stats of cycles c0 .. c1 - 1."""
        mx, w, s, z = self._lanes(theta, c0, c1)
        ef = self._mean(self.ef, w, z)
        m = self.m[c0:c1]
        if not metrics:
            return {"e_f": ef, "m": m}
        th = np.asarray(theta, dtype=np.float64)
        f_d = self.f_demo[c0:c1] / m[:, None]
        log_z = mx + np.log(z)
        evd = -(ef @ th) + f_d @ th
        return {
            "e_f": ef,
            "f_d": f_d,
            "m": m,
            "ll": -(self.f_demo[c0:c1] @ th) - m * log_z,
            "evd": evd,
            "evd_abs": np.abs(evd),
            "ed": (w * s[..., 1]).sum(axis=1) / z,
        }

    def gradient(self, theta: np.ndarray, c0: int, c1: int) -> np.ndarray:
        """maxent.gradient of cycles c0 .. c1 - 1."""
        st = self.stats(theta, c0, c1, metrics=False)
        return (st["m"] @ st["e_f"] - self.f_demo[c0:c1].sum(axis=0)) / max(st["m"].sum(), 1.0)

    def fisher_diagonal(self, theta: np.ndarray) -> np.ndarray:
        """maxent.fisher_diagonal of every cycle."""
        _, w, _, z = self._lanes(theta, 0, self.n)
        ef, ef2 = self._mean(self.ef, w, z), self._mean(self.ef2, w, z)
        return self.m @ np.maximum(ef2 - ef * ef, 0.0) / max(self.m.sum(), 1.0)
