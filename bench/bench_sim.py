"""Simulator speed: simulated seconds per wall second, against a solve_ivp baseline in the same run.

The baseline integrates the same plant equations (the same rates function, valves and friction)
with ``scipy.integrate.solve_ivp`` (RK45) tick by tick, with events for the stick/slip and end-stop
switches, so both see the same physics; only the integration differs. Accuracy is compared on the
closed-loop tracking RMSE, which must agree within 1 %.

    python bench/bench_sim.py [--ctrl backstepping] [--traj sine-1hz] [--duration 5] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics

from scipy.integrate import solve_ivp

from pneumo_cli.plant import STUCK, Plant
from pneumo_cli.session import RunRequest, execute, prepare


class SolveIvpPlant(Plant):
    """The same plant, advanced by solve_ivp over each tick (RK45, tight tolerances, events)."""

    rtol = 1e-7

    def advance(self, u1, u2, u3, u4, duration):
        c = self.constants
        rates = self._rates
        t, t_end = 0.0, duration
        state = [self.y, self.v, self.pa, self.pb, self.z]
        mode = self.mode
        offset = c.atmosphere * c.area_rod + c.load_force
        fs = self.breakaway
        q1, q2, q3, q4 = (flow_at(u) for flow_at, u in zip(self._flow_at, (u1, u2, u3, u4)))
        while t < t_end - 1e-12:
            if not self.dynamic and mode == STUCK:
                f_ext = state[2] * c.area_a - state[3] * c.area_b - offset
                if f_ext > fs and state[0] < c.stroke:
                    mode = 1
                elif f_ext < -fs and state[0] > 0.0:
                    mode = -1

            def fun(_t, x, mode=mode):
                return rates(x[0], x[1], x[2], x[3], x[4], mode, q1, q2, q3, q4)

            def hit_low(_t, x):
                return x[0]

            def hit_high(_t, x):
                return x[0] - c.stroke

            def stops(_t, x, mode=mode):
                return x[1] if (mode != STUCK and not self.dynamic) else 1.0

            for event in (hit_low, hit_high, stops):
                event.terminal = True
            hit_low.direction, hit_high.direction = -1, 1
            stops.direction = -mode if mode != STUCK else 0
            sol = solve_ivp(fun, (t, t_end), state, method="RK45", rtol=self.rtol, atol=[1e-10, 1e-9, 1e-3, 1e-3, 1e-12], events=(hit_low, hit_high, stops))
            state = list(sol.y[:, -1])
            t = sol.t[-1]
            if sol.status == 1:  # an event: apply the same switching rules as the fixed-step plant
                if sol.t_events[0].size or sol.t_events[1].size:
                    state[0] = min(max(state[0], 0.0), c.stroke)
                    state[1] = 0.0
                    mode = STUCK if not self.dynamic else mode
                elif sol.t_events[2].size:
                    f_ext = state[2] * c.area_a - state[3] * c.area_b - offset
                    state[1] = 0.0
                    mode = STUCK if abs(f_ext) <= fs else (1 if f_ext > 0 else -1)
                t = min(t + 1e-12, t_end)
        self.y, self.v, self.pa, self.pb, self.z = state
        self.mode = mode
        self.time += duration
        self._q, self._held = (q1, q2, q3, q4), (u1, u2, u3, u4)  # what accel and valve_flows() read


def run(args, baseline: bool, folder: str):
    request = RunRequest(profile="3sd-t", ctrl=args.ctrl, traj=args.traj, duration=args.duration, plots=False, out=folder,
                         set=[("backend.sim.substep", args.substep), ("backend.sim.integrator", args.integrator)], gains=args.gains)
    prepared = prepare(request)
    if baseline:
        plant = prepared.backend.plant
        replacement = SolveIvpPlant(plant.constants, plant.valves, plant.friction, plant.substep, plant.integrator)
        prepared.backend.plant = replacement
    outcome = execute(prepared, request.out, plots=False)
    return outcome.result.wall_s, outcome.metrics  # the loop alone, not the run folder's writing


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ctrl", default="backstepping")
    parser.add_argument("--traj", default="sine-1hz")
    parser.add_argument("--gains", default="simulation")
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--substep", type=float, default=1e-4)
    parser.add_argument("--integrator", default="rk2", choices=["rk4", "rk2", "euler"])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    fixed, ivp = [], []
    for i in range(args.repeat):  # interleaved, so machine load hits both alike
        wall_f, m_f = run(args, False, f"runs/bench-sim/fixed-{i}")
        wall_b, m_b = run(args, True, f"runs/bench-sim/ivp-{i}")
        fixed.append(wall_f)
        ivp.append(wall_b)
    tf, tb = statistics.median(fixed), statistics.median(ivp)
    print(f"{args.ctrl} on {args.traj}, {args.duration:g} s simulated, sub-step {args.substep * 1e3:g} ms "
          f"({args.integrator}), median of {args.repeat}")
    print(f"  fixed-step     : {args.duration / tf:7.2f} simulated s per wall s   RMSE {m_f['rmse_mm']:.5f} mm")
    print(f"  solve_ivp RK45 : {args.duration / tb:7.2f} simulated s per wall s   RMSE {m_b['rmse_mm']:.5f} mm")
    rel = abs(m_f["rmse_mm"] - m_b["rmse_mm"]) / m_b["rmse_mm"]
    print(f"  speed ratio fixed/solve_ivp: {tb / tf:.1f}x   RMSE difference {100 * rel:.2f} %")


if __name__ == "__main__":
    main()
