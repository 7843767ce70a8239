"""The robustness study of thesis 5.2, in simulation, through pneumo's Python API.

Both nonlinear controllers keep the nominal model (M = 1.532 kg, horizontal, `experiment` gains)
while the simulated plant changes: a lighter or heavier payload (plant only, through
`backend.sim.plant`: the model mismatch the thesis tested) and the vertical orientation (both
plant and controller know F_l = M·g, as in 5.2.2). Sensors are `full` (noise, low-pass, observer),
the closest the simulator comes to the rig. The shipped studies `payload` and `orientation` are
the same thing as YAML (`pneumo study payload`); this script builds one study holding both.

    python examples/python-api/robustness_study.py [--out runs/robustness] [--repetitions 5] [--executor local:2]
"""

from __future__ import annotations

import argparse

from pneumo_cli.study import parse, run_study

STUDY = {
    "name": "robustness",
    "description": "5.2: payload (plant only) and orientation (plant and controller)",
    "profile": "3sd-t",
    "controllers": ["inverse-dynamics", "backstepping"],
    "gain_sets": ["experiment"],
    "trajectories": ["step-20mm", "sine-1hz"],
    "sensors": ["full"],
    "nominal": "1.532 kg",
    "scenarios": [
        {"name": "1.532 kg"},
        {"name": "2.326 kg", "plant": {"load.moving_mass": "2.326 kg"}},
        {"name": "1.106 kg", "plant": {"load.moving_mass": "1.106 kg"}},
        {"name": "vertical", "set": {"load.orientation": "vertical"}},
    ],
    "thesis": {
        "source": "Tables 5.2.2 and 5.2.4 (rig experiments, mean of five)",
        "rmse_mm": {
            "1.532 kg": {"inverse-dynamics": [0.0611, 0.1241], "backstepping": [0.0737, 0.1359]},
            "2.326 kg": {"inverse-dynamics": [0.0595, 0.1612], "backstepping": [0.0656, 0.1549]},
            "1.106 kg": {"inverse-dynamics": ["unstable", "unstable"], "backstepping": ["unstable", "unstable"]},
            "vertical": {"inverse-dynamics": [0.1636, 0.2971], "backstepping": [0.0970, 0.3547]},
        },
    },
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/robustness")
    parser.add_argument("--repetitions", type=int, default=1)
    parser.add_argument("--executor", default="local")
    args = parser.parse_args()
    result = run_study(parse(STUDY, "robustness_study.py"), out=args.out, executor=args.executor,
                       repetitions=args.repetitions, resume=False)
    print(result.text())


if __name__ == "__main__":
    main()
