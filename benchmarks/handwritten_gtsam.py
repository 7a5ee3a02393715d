"""The baseline rfgraph is measured against: a plain GTSAM script for a range-only log.

Usage::

    python benchmarks/handwritten_gtsam.py LOG.mcap -o OUTDIR

What a user would write without rfgraph: read the v1 MCAP log with the plain ``mcap`` reader
and ``json``, build a graph of GTSAM's own C++ factors only, and run GTSAM's C++
``LevenbergMarquardtOptimizer`` once from the odometry (dead-reckoning) initialisation. It
imports nothing from rfgraph. It handles Odometry, PosePrior, Range (to emitters and peers),
Altitude and EmitterPrior; Tdoa is counted and ignored (it would need a Python factor).

The graph is the same as rfgraph's, so that both minimise the same cost:

- keyframes: every Odometry stamp, plus one at every measurement stamp farther than 1 ms from
  an Odometry stamp, obtained by splitting the odometry increment (SE(3) interpolation, sigmas
  times sqrt(fraction)), as ``rfgraph.graph.assembler`` does; ``BetweenFactorPose3``
   between keyframes;
- ``PriorFactorPose3`` from each PosePrior (position sigmas rotated into the body frame);
- ``RangeFactor3D`` (emitter) / ``RangeFactorPose3`` (peer) behind a Huber kernel, k = 1.345;
- ``PoseTranslationPrior3D`` with sigmas (inf, inf, sigma) for Altitude;
- ``PriorFactorPoint3`` with infinite sigmas on the unknown axes for EmitterPrior.

Beacon initial values (no ground truth): linear least-squares trilateration from the
dead-reckoned positions (each range equation minus their mean). When the positions are
(nearly) coplanar, only the in-plane coordinates are solved and the out-of-plane one comes
from an EmitterPrior on that axis if there is one, else the plane itself.

Writes ``OUTDIR/emitters.json`` (positions, solver figures, internal timings) and
``OUTDIR/trajectories.csv``; prints one line of JSON with the same figures.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
import time
from collections import defaultdict
from pathlib import Path

import gtsam
import numpy as np
from mcap.reader import make_reader

SNAP_S = 1e-3
"""A measurement within this of an Odometry stamp uses that pose (s)."""
HUBER_K = 1.345
"""Huber threshold (sigmas) on ranges, as rfgraph's default."""
RELATIVE_TOLERANCE = 1e-7
ABSOLUTE_TOLERANCE = 1e-9
MAX_ITERATIONS = 100


def read_log(path: Path) -> dict[str, list[dict]]:
    """Every JSON message of the log, grouped by schema name, in log order."""
    out: dict[str, list[dict]] = defaultdict(list)
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages():
            if schema is not None and schema.name.startswith("rfgraph."):
                out[schema.name].append(json.loads(message.data))
    return out


def pose(position: list[float], quat_xyzw: list[float]) -> gtsam.Pose3:
    x, y, z, w = quat_xyzw
    return gtsam.Pose3(gtsam.Rot3.Quaternion(w, x, y, z), np.asarray(position, dtype=float))


def sigmas3(value: float | list[float] | None, default: float) -> np.ndarray:
    if value is None:
        return np.full(3, default)
    return np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()


class Track:
    """One drone's keyframes: stamps, keys and dead-reckoned initial poses (base frame)."""

    def __init__(self, index: int, odometry: list[dict], extra_stamps: list[float]) -> None:
        self.index = index
        odometry = sorted(odometry, key=lambda m: m["stamp"])
        self.odom_stamps: list[float] = []
        self.odom_poses: list[gtsam.Pose3] = []
        self.odom_sigmas: list[np.ndarray] = []
        for m in odometry:
            if self.odom_stamps and m["stamp"] <= self.odom_stamps[-1] + SNAP_S:
                continue  # repeated stamp: zero-length increment
            self.odom_stamps.append(m["stamp"])
            self.odom_poses.append(pose(m["position"], m["orientation"]))
            sr = np.maximum(sigmas3(m.get("sigma_rotation"), 0.005), 1e-5)
            sp = np.maximum(sigmas3(m.get("sigma_position"), 0.05), 1e-4)
            self.odom_sigmas.append(np.concatenate([sr, sp]))
        self.extra = sorted(
            s for s in set(extra_stamps) if self.odom_stamps[0] <= s <= self.odom_stamps[-1]
        )
        self.stamps: list[float] = []
        self.keys: list[int] = []

    def key_at(self, stamp: float) -> int | None:
        i = bisect.bisect_left(self.stamps, stamp - SNAP_S)
        if i < len(self.stamps) and abs(self.stamps[i] - stamp) <= SNAP_S:
            return self.keys[i]
        return None

    def build(
        self, base_T_odom: gtsam.Pose3, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> None:
        """Keyframes, their initial values, and the between factors joining them."""
        j = 0
        for i, (t1, p1) in enumerate(zip(self.odom_stamps, self.odom_poses, strict=True)):
            if i == 0:
                self._add(t1, base_T_odom.compose(p1), values)
                continue
            t0, p0 = self.odom_stamps[i - 1], self.odom_poses[i - 1]
            while j < len(self.extra) and self.extra[j] <= t0 + SNAP_S:
                j += 1
            inner = []
            while j < len(self.extra) and self.extra[j] < t1 - SNAP_S:
                inner.append(self.extra[j])
                j += 1
            delta = gtsam.Pose3.Logmap(p0.between(p1))
            prev_pose, prev_t = p0, t0
            for s in [*inner, t1]:
                cur = (
                    p1 if s == t1 else p0.compose(gtsam.Pose3.Expmap((s - t0) / (t1 - t0) * delta))
                )
                frac = (s - prev_t) / (t1 - t0)
                increment = prev_pose.between(cur)
                noise = gtsam.noiseModel.Diagonal.Sigmas(self.odom_sigmas[i] * math.sqrt(frac))
                prev_key = self.keys[-1]
                init = values.atPose3(prev_key).compose(increment)
                key = self._add(s, init, values)
                graph.add(gtsam.BetweenFactorPose3(prev_key, key, increment, noise))
                prev_pose, prev_t = cur, s

    def _add(self, stamp: float, init: gtsam.Pose3, values: gtsam.Values) -> int:
        key = gtsam.symbol("x", (self.index << 32) | len(self.keys))
        values.insert(key, init)
        self.stamps.append(stamp)
        self.keys.append(key)
        return key


def pose_prior_factor(key: int, m: dict) -> gtsam.PriorFactorPose3:
    p = pose(m["position"], m["orientation"])
    R = p.rotation().matrix()
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag(sigmas3(m["sigma_rotation"], 0.0) ** 2)
    cov[3:, 3:] = R.T @ np.diag(sigmas3(m["sigma_position"], 0.0) ** 2) @ R
    return gtsam.PriorFactorPose3(key, p, gtsam.noiseModel.Gaussian.Covariance(cov))


def trilaterate(anchors: np.ndarray, ranges: np.ndarray, known_z: float | None) -> np.ndarray:
    """Linear least-squares position from ranges to known anchors (m)."""
    centre = anchors.mean(axis=0)
    a = anchors - centre
    b = 0.5 * (np.sum(a**2, axis=1) - ranges**2)
    b -= b.mean()
    _, s, vt = np.linalg.svd(a, full_matrices=False)
    planar = s[-1] < 2e-2 * s[0]
    basis = vt[:2] if planar else vt
    x, *_ = np.linalg.lstsq(a @ basis.T, b, rcond=None)
    e = centre + x @ basis
    if planar and known_z is not None and abs(vt[2][2]) > 0.5:
        e = e + (known_z - e[2]) / vt[2][2] * vt[2]
    return e


def solve(path: Path) -> dict:
    t0 = time.perf_counter()
    log = read_log(path)
    t_read = time.perf_counter()
    ranges, peers, alts = [], [], log.get("rfgraph.Altitude", [])
    for m in log.get("rfgraph.Range", []):
        (ranges if m.get("emitter") is not None else peers).append(m)
    by_drone: dict[str, list[float]] = defaultdict(list)
    for m in [*ranges, *alts]:
        by_drone[m["drone"]].append(m["stamp"])
    for m in peers:
        by_drone[m["drone"]].append(m["stamp"])
        by_drone[m["peer"]].append(m["stamp"])
    odometry: dict[str, list[dict]] = defaultdict(list)
    for m in log.get("rfgraph.Odometry", []):
        odometry[m["drone"]].append(m)
    priors = {}
    for m in log.get("rfgraph.PosePrior", []):
        priors.setdefault(m["drone"], m)

    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    tracks: dict[str, Track] = {}
    for i, drone in enumerate(sorted(odometry)):
        tr = tracks[drone] = Track(i, odometry[drone], by_drone[drone])
        first = tr.odom_poses[0]
        if drone in priors:
            base_T_odom = pose(priors[drone]["position"], priors[drone]["orientation"]).compose(
                first.inverse()
            )
        else:
            base_T_odom = first.inverse()
        tr.build(base_T_odom, graph, values)
        if drone in priors:
            key = tr.key_at(priors[drone]["stamp"]) or tr.keys[0]
            graph.add(pose_prior_factor(key, priors[drone]))
        elif i == 0:
            noise = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)
            graph.add(gtsam.PriorFactorPose3(tr.keys[0], gtsam.Pose3(), noise))

    huber = gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K)
    emitters = sorted({m["emitter"] for m in ranges})
    ekey = {e: gtsam.symbol("l", i) for i, e in enumerate(emitters)}
    rows: dict[str, list[tuple[np.ndarray, float]]] = defaultdict(list)
    for m in ranges:
        key = tracks[m["drone"]].key_at(m["stamp"]) if m["drone"] in tracks else None
        if key is None:
            continue
        noise = gtsam.noiseModel.Robust.Create(
            huber, gtsam.noiseModel.Isotropic.Sigma(1, m["sigma"])
        )
        graph.add(gtsam.RangeFactor3D(key, ekey[m["emitter"]], m["range"], noise))
        rows[m["emitter"]].append((values.atPose3(key).translation(), m["range"]))
    for m in peers:
        ka = tracks[m["drone"]].key_at(m["stamp"]) if m["drone"] in tracks else None
        kb = tracks[m["peer"]].key_at(m["stamp"]) if m["peer"] in tracks else None
        if ka is not None and kb is not None:
            noise = gtsam.noiseModel.Robust.Create(
                huber, gtsam.noiseModel.Isotropic.Sigma(1, m["sigma"])
            )
            graph.add(gtsam.RangeFactorPose3(ka, kb, m["range"], noise))
    for m in alts:
        key = tracks[m["drone"]].key_at(m["stamp"]) if m["drone"] in tracks else None
        if key is not None:
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([np.inf, np.inf, m["sigma"]]))
            graph.add(gtsam.PoseTranslationPrior3D(key, np.array([0.0, 0.0, m["altitude"]]), noise))
    known_z: dict[str, float] = {}
    for m in log.get("rfgraph.EmitterPrior", []):
        if m["emitter"] not in ekey:
            continue
        sig = np.array([np.inf if s is None else s for s in m["sigma"]])
        if m["sigma"][2] is not None:
            known_z[m["emitter"]] = m["position"][2]
        noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
        graph.add(gtsam.PriorFactorPoint3(ekey[m["emitter"]], np.asarray(m["position"]), noise))
    for e in emitters:
        anchors = np.array([r[0] for r in rows[e]])
        dist = np.array([r[1] for r in rows[e]])
        values.insert(ekey[e], trilaterate(anchors, dist, known_z.get(e)))
    t_build = time.perf_counter()

    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(RELATIVE_TOLERANCE)
    params.setAbsoluteErrorTol(ABSOLUTE_TOLERANCE)
    params.setMaxIterations(MAX_ITERATIONS)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    initial_error = graph.error(values)
    result = optimizer.optimize()
    t_solve = time.perf_counter()
    return {
        "emitters": {e: np.asarray(result.atPoint3(ekey[e])).tolist() for e in emitters},
        "initial_emitters": {e: np.asarray(values.atPoint3(ekey[e])).tolist() for e in emitters},
        "tracks": {
            d: (
                tr.odom_stamps,
                [result.atPose3(tr.key_at(s)).translation() for s in tr.odom_stamps],
            )
            for d, tr in tracks.items()
        },
        "iterations": int(optimizer.iterations()),
        "initial_error": float(initial_error),
        "final_error": float(graph.error(result)),
        "factors": int(graph.size()),
        "variables": int(values.size()),
        "ignored_tdoa": len(log.get("rfgraph.Tdoa", [])),
        "timing_s": {
            "read": t_read - t0,
            "build": t_build - t_read,
            "solve": t_solve - t_build,
        },
    }


def write(out: dict, outdir: Path) -> None:
    outdir.mkdir(parents=True, exist_ok=True)
    lines = ["drone,stamp_s,x_m,y_m,z_m"]
    for d, (stamps, xyz) in out.pop("tracks").items():
        lines += [
            f"{d},{s:.6f},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f}"
            for s, p in zip(stamps, xyz, strict=True)
        ]
    (outdir / "trajectories.csv").write_text("\n".join(lines) + "\n")
    (outdir / "emitters.json").write_text(json.dumps(out, indent=2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("-o", "--output", type=Path, required=True)
    args = ap.parse_args(argv)
    out = solve(args.log)
    write(out, args.output)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
