"""Control benchmark: step time of guidance + CLIK for a 10-link USM, and the accuracy figures.

Run: ``.venv/bin/python benchmarks/bench_control.py [--steps N]``. The timed loop is a closed-loop
hairpin (kappa = 0.5 1/m) mission at 100 Hz; only ``ControlLaw.step`` is timed, pinned to one
core where the OS allows it. Accuracy figures are the section 15.4 cases of the issue.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time

import numpy as np

from usm_autonomy.control.kinematics import eelume_like_geometry, integrate_kinematics
from usm_autonomy.control.law import ControlLaw, ControlParams
from usm_autonomy.control.modes import ControlMode
from usm_autonomy.control.scenarios import make_scenario, run_scenario, with_guidance

STEP_TARGET_MS = 0.2
PERIOD_MS = 10.0


def _line(name: str, value: float, target: str, ok: bool | None, unit: str) -> None:
    verdict = "" if ok is None else ("PASS" if ok else "FAIL")
    print(f"  {name:<60} {value:>10.4f} {unit:<5} target {target:<11} {verdict}")


def bench_step(steps: int) -> tuple[np.ndarray, int]:
    geo = eelume_like_geometry()
    sc = make_scenario("hairpin05", geo)
    dt = 0.01
    times: list[int] = []
    total = 0
    while total < steps + 200:
        law = ControlLaw(geo, sc.params)
        law.set_path(sc.path)
        st = sc.initial_state
        k = 0
        while total < steps + 200:
            t0 = time.perf_counter_ns()
            out = law.step(k * dt, st.R_wb, st.p_w, st.q)
            t1 = time.perf_counter_ns()
            if out.mode is not ControlMode.MOVE_FULL_BODY:
                break
            times.append(t1 - t0)
            total += 1
            k += 1
            st = integrate_kinematics(geo, st, out.twist_b, out.qdot, dt)
    arr = np.array(times[200:], dtype=float) / 1e6
    return arr, int(np.sum(arr > PERIOD_MS))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=5000, help="timed control steps (>= 2000)")
    args = ap.parse_args()
    steps = max(2000, args.steps)
    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        print(f"pinned to CPU {cpus[-1]}")
    print("== one control step (guidance + projections + CLIK), 10-link USM, hairpin mission")
    gc.collect()
    t_ms, missed = bench_step(steps)
    mean, p50, p99 = float(t_ms.mean()), float(np.median(t_ms)), float(np.percentile(t_ms, 99))
    _line(f"step time mean over {t_ms.size} steps", mean, f"<= {STEP_TARGET_MS}",
          mean <= STEP_TARGET_MS, "ms")
    _line("step time p50", p50, f"<= {STEP_TARGET_MS}", p50 <= STEP_TARGET_MS, "ms")
    _line("step time p99", p99, "info", None, "ms")
    _line("step time max", float(t_ms.max()), "info", None, "ms")
    _line(f"steps over the {PERIOD_MS:.0f} ms period (100 Hz deadline)", missed, "0",
          missed == 0, "")

    print("== accuracy (kinematic closed loop, section 15.4)")
    prm = ControlParams()
    line = run_scenario("line", prm).metrics
    _line("line 10 m: overshoot from a 2 m offset", line.overshoot_m, "< 0.1", line.overshoot_m
          < 0.1, "m")
    _line("line: steady-state base cross-track (max)", line.base.cross.ss_max, "info", None, "m")
    for case in ("hairpin05", "hairpin033", "helix"):
        m = run_scenario(case, prm).metrics
        tips = max(m.head.ss_distance_max, m.tail.ss_distance_max)
        target = case == "hairpin05"
        base_ss = math.hypot(m.base.cross.ss_max, m.base.vertical.ss_max)
        _line(f"{case}: steady-state base cross-track/vertical (max)", base_ss, "<= 0.05",
              base_ss <= 0.05 if target else None, "m")
        _line(f"{case}: steady-state end-effector error (max)", tips, "<= 0.10",
              tips <= 0.10 if target else None, "m")
        _line(f"{case}: full-body deviation, any joint (ss max)", m.full_body_ss_max_m, "info",
              None, "m")
        _line(f"{case}: peak yaw rate", m.peak_yaw_rate_rad_s, "info", None, "rad/s")
    los = run_scenario("current", with_guidance(prm, law="los")).metrics
    ilos = run_scenario("current", with_guidance(prm, law="ilos")).metrics
    _line("0.2 m/s cross current, LOS: steady offset", los.base.cross.ss_bias, "> 0 (shown)",
          los.base.cross.ss_bias > 0.05, "m")
    _line("0.2 m/s cross current, ILOS: steady offset (max |.|)", ilos.base.cross.ss_max,
          "<= 0.05", ilos.base.cross.ss_max <= 0.05, "m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
