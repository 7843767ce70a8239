"""The robustness study of thesis 5.2, in simulation, through pneumo's Python API.

Both nonlinear controllers keep the nominal model (M = 1.532 kg, horizontal, `experiment` gains)
while the simulated plant changes: a lighter or heavier payload (plant only, through
`backend.sim.plant`: the model mismatch the thesis tested) and the vertical orientation (both
plant and controller know F_l = M·g, as in 5.2.2). Sensors are `full` (noise, low-pass, observer),
the closest the simulator comes to the rig. The thesis's numbers are experimental (Tables 5.2.2
and 5.2.4) and are printed for the trend only.

    python examples/python-api/robustness_study.py [--out runs/robustness] [--sensors full]
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
from pathlib import Path

from pneumo_cli.report import classify
from pneumo_cli.session import RunRequest, simulate

# Tables 5.2.2 and 5.2.4 (experiments, mean of five): (controller, variant, trajectory) -> RMSE mm.
THESIS = {
    ("inverse-dynamics", "1.532 kg", "step-20mm"): 0.0611, ("inverse-dynamics", "1.532 kg", "sine-1hz"): 0.1241,
    ("inverse-dynamics", "2.326 kg", "step-20mm"): 0.0595, ("inverse-dynamics", "2.326 kg", "sine-1hz"): 0.1612,
    ("inverse-dynamics", "1.106 kg", "step-20mm"): "unstable", ("inverse-dynamics", "1.106 kg", "sine-1hz"): "unstable",
    ("inverse-dynamics", "vertical", "step-20mm"): 0.1636, ("inverse-dynamics", "vertical", "sine-1hz"): 0.2971,
    ("backstepping", "1.532 kg", "step-20mm"): 0.0737, ("backstepping", "1.532 kg", "sine-1hz"): 0.1359,
    ("backstepping", "2.326 kg", "step-20mm"): 0.0656, ("backstepping", "2.326 kg", "sine-1hz"): 0.1549,
    ("backstepping", "1.106 kg", "step-20mm"): "unstable", ("backstepping", "1.106 kg", "sine-1hz"): "unstable",
    ("backstepping", "vertical", "step-20mm"): 0.0970, ("backstepping", "vertical", "sine-1hz"): 0.3547,
}
VARIANTS = {
    "1.532 kg": [],
    "2.326 kg": [("backend.sim.plant.load.moving_mass", "2.326 kg")],
    "1.106 kg": [("backend.sim.plant.load.moving_mass", "1.106 kg")],
    "vertical": [("load.orientation", "vertical")],
}


def run(controller: str, variant: str, trajectory: str, out: Path, sensors: str):
    request = RunRequest(profile="3sd-t", ctrl=controller, traj=trajectory, gains="experiment", sensors=sensors,
                         set=VARIANTS[variant], plots=False,
                         out=out / f"{controller}-{variant.replace(' ', '')}-{trajectory}")
    outcome = simulate(request)
    log = outcome.result.recorder.as_arrays()
    status, _ = classify(log, outcome.prepared.trajectory.rise_end_s, outcome.prepared.system.cylinder.stroke_m,
                         outcome.result.stop_reason)
    return controller, variant, trajectory, outcome.metrics["rmse_mm"], status


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/robustness"))
    parser.add_argument("--sensors", default="full", choices=["ideal", "observer", "full"])
    args = parser.parse_args()
    jobs = [(c, v, t) for c in ("inverse-dynamics", "backstepping") for v in VARIANTS for t in ("step-20mm", "sine-1hz")]
    with futures.ProcessPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(run, *zip(*jobs), [args.out] * len(jobs), [args.sensors] * len(jobs)))
    print(f"{'controller':18} {'plant':10} {'trajectory':10} {'RMSE mm':>9}  {'status':22} thesis (experiment)")
    for controller, variant, trajectory, rmse, status in results:
        thesis = THESIS[(controller, variant, trajectory)]
        print(f"{controller:18} {variant:10} {trajectory:10} {rmse:9.4f}  {status:22} {thesis}")


if __name__ == "__main__":
    main()
