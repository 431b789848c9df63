"""Training on a GPU: a training's cycles uploaded once, in rows of 64 policies without padding to the largest
cycle (the store of kernels/likelihood.py), the per-cycle statistics of any run of its cycles from one launch
of kernels/likelihood.py with the kernel's lanes combined on the host in a fixed order (float64), and whole
epochs of mini-batch gradient ascent on the device (three launches a mini-batch, no copy back until the epoch
ends). No atomics: a training run gives the same weights every time on one device; the same figures as the
NumPy training (irl/train.py HostCycles) up to float32 rounding (tests/test_irl.py compares them on the CPU
backend)."""

from __future__ import annotations

import numpy as np
import warp as wp

from drive_irl.errors import InputError
from drive_irl.kernels.layout import vecK
from drive_irl.kernels.likelihood import LANES, ascent_step, cycle_means, lane_sums
from drive_irl.planner_warp.warp_init import init_warp

STAGING = 8 << 20
"""feature values a chunk of cycles is normalized in (host memory, pinned on a GPU) before its upload"""


class DeviceCycles:
    """Cycles (irl/train.py collect_cycles: raw features, time-averaged distance, demonstration rows, car),
    normalized by ``scales`` and uploaded to ``device``. ``base``: a DeviceCycles of this list's first cycles:
    its store is copied on the device and only the rest are uploaded (a re-recording's cycles joining a
    training set)."""

    def __init__(self, cycles: list, scales: np.ndarray, device: str, base: DeviceCycles | None = None):
        init_warp()
        self.device = dev = wp.get_device(device)
        self.n = n_cyc = len(cycles)
        k = len(scales)
        counts = np.array([len(c[1]) for c in cycles], dtype=np.int64)
        if n_cyc == 0 or (base is not None and base.n > n_cyc):
            raise ValueError("no cycles, or fewer than the base holds")
        q = -(-counts // LANES)  # rows of LANES policies a feature
        drows = np.concatenate([[0], np.cumsum(q)[:-1]])
        rows = k * drows
        n_rows = int(q.sum())
        need = 4 * (k + 1) * n_rows * LANES + n_cyc * (LANES * (4 + 12 + 8 * k) + 16 * k + 16)
        free = dev.free_memory if dev.is_cuda else None
        if k * n_rows >= 2**31 or (free is not None and need > 0.9 * free):
            raise InputError(
                f"the training set ({n_cyc} cycles, {int(counts.sum())} policies, {need / 2**30:.1f} GiB) does not "
                f"fit on {dev}"
                + (f" ({free / 2**30:.1f} GiB free)" if free is not None else "")
                + ": train with --device cpu, or on fewer buffers",
                key="--device",
            )
        self.rows, self.drows, self.q = rows, drows, q
        """first feature row, first distance row and rows a feature of each cycle (kernels/likelihood.py)"""
        done = 0 if base is None else base.n
        self.m = np.array([len(c[2]) for c in cycles], dtype=np.float64)
        """demonstrations of each cycle"""
        f_demo = np.zeros((n_cyc, k))
        if base is not None:
            f_demo[:done] = base.f_demo
        for i in range(done, n_cyc):  # the rows as the normalized float32 features hold them, summed in float64
            f, _, idx, _ = cycles[i]
            f_demo[i] = (f[idx] / scales).astype(np.float32).astype(np.float64).sum(axis=0)
        self.f_demo = f_demo
        """(C, K) the sum of each cycle's demonstrations' features"""
        self.feats = wp.zeros((k * n_rows, LANES), dtype=wp.float32, device=dev)
        self.dist = wp.zeros((n_rows, LANES), dtype=wp.float32, device=dev)
        self.rows_dev = wp.array(rows.astype(np.int32), dtype=wp.int32, device=dev)
        self.drows_dev = wp.array(drows.astype(np.int32), dtype=wp.int32, device=dev)
        self.counts = wp.array(counts.astype(np.int32), dtype=wp.int32, device=dev)
        if done:
            kept = int(drows[done]) if done < n_cyc else n_rows
            wp.copy(self.feats, base.feats, count=k * kept * LANES)
            wp.copy(self.dist, base.dist, count=kept * LANES)
        self._upload(cycles, scales, done)
        self.demos = wp.array(self.m, dtype=wp.float64, device=dev)
        self.f_demo_dev = wp.array(f_demo, dtype=wp.float64, device=dev)
        self.theta = wp.zeros((1, k), dtype=wp.float32, device=dev)
        self.mask = wp.zeros(k, dtype=wp.float64, device=dev)
        self.top, self.sums, self.ef, self.ef2 = self._lane_arrays(n_cyc)
        self._room = (0, 0)
        """(weight vectors, rows of the per-lane arrays) the epoch's arrays hold (:meth:`_epoch_arrays`)"""
        self._steps = None
        """the recorded launches of an epoch's step (:meth:`epochs`)"""

    def _lane_arrays(self, rows: int) -> tuple[wp.array, ...]:
        """lane_sums' outputs for ``rows`` (weight vector, cycle) rows."""
        dev = self.device
        ef = wp.zeros((rows, LANES), dtype=vecK, device=dev)
        return (
            wp.zeros((rows, LANES), dtype=wp.float32, device=dev),
            wp.zeros((rows, LANES), dtype=wp.vec3, device=dev),
            ef,
            wp.zeros_like(ef),
        )

    def _epoch_arrays(self, n_vec: int, batch: int) -> None:
        """The arrays of :meth:`epochs` for n_vec weight vectors and mini-batches of at most ``batch`` cycles (kept
        while they fit; the step's launches are recorded again where they are made anew)."""
        if n_vec <= self._room[0] and n_vec * batch <= self._room[1]:
            return
        dev, k = self.device, len(self.f_demo[0])
        n_vec, rows = max(n_vec, self._room[0]), max(n_vec * batch, self._room[1])
        self.theta_s = wp.zeros((n_vec, k), dtype=wp.float32, device=dev)
        self.theta64, self.adam_m, self.adam_v, self.gsum = (
            wp.zeros((n_vec, k), dtype=wp.float64, device=dev) for _ in range(4)
        )
        self.l2 = wp.zeros(n_vec, dtype=wp.float64, device=dev)
        self.step_lanes = self._lane_arrays(rows)
        self.mean = wp.zeros((rows, k), dtype=wp.float64, device=dev)
        self._room = (n_vec, rows)
        self._steps = None

    def _upload(self, cycles: list, scales: np.ndarray, first: int) -> None:
        """Cycles first .. of ``cycles`` normalized (f / scales in float64, rounded to float32, as
        make_cycle_set) into the store's layout, a chunk of cycles at a time in staging memory, and copied."""
        k, w = len(scales), LANES
        size = max(STAGING, k * int(self.q.max()) * w)
        pinned = self.device.is_cuda
        st_f = wp.zeros(size, dtype=wp.float32, device="cpu", pinned=pinned)
        st_d = wp.zeros(size // k, dtype=wp.float32, device="cpu", pinned=pinned)
        hf, hd = st_f.numpy(), st_d.numpy()  # views of the staging memory
        col = scales[:, None]
        i = first
        while i < len(cycles):
            r0, used = int(self.drows[i]), 0  # distance rows; feature rows are k times as many
            while i < len(cycles) and used + k * int(self.q[i]) * w <= size:
                f, d, _, _ = cycles[i]
                c, q = len(d), int(self.q[i])
                block = hf[used : used + k * q * w].reshape(k, q * w)
                np.divide(f.T, col, out=block[:, :c], casting="same_kind")
                block[:, c:] = 0.0
                dd = hd[used // k : used // k + q * w]
                dd[:c] = d
                dd[c:] = 0.0
                used += k * q * w
                i += 1
            wp.copy(self.feats, st_f, dest_offset=k * r0 * w, count=used)
            wp.copy(self.dist, st_d, dest_offset=r0 * w, count=used // k)
            wp.synchronize_device(self.device)  # the staging memory is written again next

    def _lanes(self, theta: np.ndarray, c0: int, c1: int) -> tuple[np.ndarray, ...]:
        b = c1 - c0
        self.theta.assign(np.asarray(theta, dtype=np.float32)[None, :])
        self._launch_lanes(c0, b)
        top = self.top[:b].numpy().astype(np.float64)
        w = np.exp(top - top.max(axis=1, keepdims=True))  # each lane's share, relative to the cycle's largest logit
        s = self.sums[:b].numpy().astype(np.float64)
        z = (w * s[..., 0]).sum(axis=1)
        return top.max(axis=1), w, s, z, top

    def _launch_lanes(self, c0: int, b: int) -> None:
        wp.launch(
            lane_sums,
            dim=(b, LANES),
            inputs=[self.feats, self.dist, self.rows_dev, self.drows_dev, self.counts, self.theta, int(c0), b],
            outputs=[self.top, self.sums, self.ef, self.ef2],
            device=self.device,
        )

    @staticmethod
    def _mean(lanes: wp.array, w: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(B, K) the expectation over each cycle's policies of what ``lanes`` summed per lane."""
        return np.einsum("cl,clk->ck", w, lanes[: len(z)].numpy().astype(np.float64)) / z[:, None]

    def stats(self, theta: np.ndarray, c0: int = 0, c1: int | None = None, metrics: bool = True) -> dict:
        """maxent.cycle_stats of cycles c0 .. c1 - 1 (all by default)."""
        c1 = self.n if c1 is None else c1
        mx, w, s, z, top = self._lanes(theta, c0, c1)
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
            "od": s[np.arange(len(top)), np.argmax(top, axis=1), 2],  # the optimal policy's distance
        }

    def gradient(self, theta: np.ndarray, c0: int, c1: int) -> np.ndarray:
        """maxent.gradient of cycles c0 .. c1 - 1."""
        st = self.stats(theta, c0, c1, metrics=False)
        return (st["m"] @ st["e_f"] - self.f_demo[c0:c1].sum(axis=0)) / max(st["m"].sum(), 1.0)

    def epoch(self, theta, opt, pairs, l2: float, mask: np.ndarray, nonnegative: bool):
        """Adam ascent steps over the mini-batches ``pairs`` (cycles c0 .. c1 - 1 each, in order) on the device:
        (the new weights, the sum of each step's gradient x its cycles); ``opt``'s moments and step count
        follow, as irl/train.py HostCycles.epoch leaves them (:meth:`epochs` with one weight vector)."""
        th, gs = self.epochs(np.asarray(theta, dtype=np.float64)[None, :], [opt], pairs, [l2], mask, nonnegative)
        return th[0], gs[0]

    def epochs(self, thetas: np.ndarray, opts: list, pairs, l2s, mask: np.ndarray, nonnegative: bool):
        """:meth:`epoch` for S weight vectors side by side ((S, K) ``thetas``, an Adam and a prior strength each,
        the same mini-batches; their Adams at one step count), three launches a step for all of them
        (lane_sums, cycle_means, ascent_step; recorded once, their arguments set per step): ((S, K) new
        weights, (S, K) sums of gradient x cycles), each as :meth:`epoch` alone would give it."""
        n_vec, k = thetas.shape
        if len({o.t for o in opts}) != 1:
            raise ValueError("the weight vectors' Adams must be at one step count")
        self._epoch_arrays(n_vec, max(c1 - c0 for c0, c1 in pairs))
        room = self._room[0]

        def rows(a: np.ndarray) -> np.ndarray:  # padded to the arrays' weight vectors
            return np.concatenate([a, np.zeros((room - n_vec, k))]) if room > n_vec else a

        self.theta64.assign(rows(np.asarray(thetas, dtype=np.float64)))
        self.theta_s.assign(rows(np.asarray(thetas, dtype=np.float64)).astype(np.float32))
        zeros = np.zeros(k)
        self.adam_m.assign(rows(np.stack([zeros if o.m is None else o.m for o in opts])))
        self.adam_v.assign(rows(np.stack([zeros if o.v is None else o.v for o in opts])))
        self.l2.assign(np.concatenate([np.asarray(l2s, dtype=np.float64), np.zeros(room - n_vec)]))
        self.gsum.zero_()
        self.mask.assign(np.asarray(mask, dtype=np.float64))
        if self._steps is None:
            self._steps = self._record_step(k)
        lanes, means, step = self._steps
        opt = opts[0]
        hyper = (float(opt.lr), float(opt.b1), float(opt.b2), float(opt.eps))
        for i, v in enumerate(hyper):
            step.set_param_at_index(7 + i, v)
        step.set_param_at_index(13, int(bool(nonnegative)))
        for c0, c1 in pairs:
            b = c1 - c0
            t = opt.t + 1
            for o in opts:
                o.t = t
            lanes.set_dim((n_vec * b, LANES))
            lanes.set_param_at_index(6, int(c0))
            lanes.set_param_at_index(7, int(b))
            lanes.launch()
            means.set_dim((n_vec * b, k))
            means.launch()
            step.set_dim((n_vec, k))
            step.set_param_at_index(4, int(c0))
            step.set_param_at_index(5, int(b))
            step.set_param_at_index(11, 1.0 - opt.b1**t)
            step.set_param_at_index(12, 1.0 - opt.b2**t)
            step.launch()
        am, av = self.adam_m.numpy(), self.adam_v.numpy()
        for i, o in enumerate(opts):
            o.m, o.v = am[i].copy(), av[i].copy()
        return self.theta64.numpy()[:n_vec].copy(), self.gsum.numpy()[:n_vec].copy()

    def _record_step(self, k: int):
        """The three launches of a step, recorded (wp.Launch) with placeholder arguments."""
        dev, f = self.device, 0.0
        top, sums, ef, ef2 = self.step_lanes
        lanes = wp.launch(
            lane_sums,
            dim=(1, LANES),
            inputs=[self.feats, self.dist, self.rows_dev, self.drows_dev, self.counts, self.theta_s, 0, 1],
            outputs=[top, sums, ef, ef2],
            device=dev,
            record_cmd=True,
        )
        means = wp.launch(
            cycle_means,
            dim=(1, k),
            inputs=[top, sums, ef],
            outputs=[self.mean],
            device=dev,
            record_cmd=True,
        )
        step = wp.launch(
            ascent_step,
            dim=(1, k),
            inputs=[self.mean, self.demos, self.f_demo_dev, self.mask, 0, 1, self.l2, f, f, f, f, 1.0, 1.0, 0],
            outputs=[self.theta64, self.theta_s, self.adam_m, self.adam_v, self.gsum],
            device=dev,
            record_cmd=True,
        )
        return lanes, means, step

    def fisher_diagonal(self, theta: np.ndarray) -> np.ndarray:
        """maxent.fisher_diagonal of every cycle."""
        _, w, _, z, _ = self._lanes(theta, 0, self.n)
        ef, ef2 = self._mean(self.ef, w, z), self._mean(self.ef2, w, z)
        return self.m @ np.maximum(ef2 - ef * ef, 0.0) / max(self.m.sum(), 1.0)
