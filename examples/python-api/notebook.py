# %% [markdown]
# # pneumo in a notebook
# Cells for Jupyter (or VS Code's "# %%" cells): a simulation in memory, a run folder read back,
# a small study as a pandas DataFrame, and your own plot. Needs `pip install 'pneumo[pandas]'`.
# Nothing here switches matplotlib's backend: pneumo draws its PNGs on matplotlib's object API.

# %%
from pathlib import Path

from pneumo_cli.results import load_run, simulate_in_memory
from pneumo_cli.study import parse, run_study

# %% A simulation in memory: no run folder, the log as numpy arrays with units in the names.
run = simulate_in_memory("3sd-t", ctrl="backstepping", traj="sine-1hz", duration=2.0, sensors="full")
print(run.metrics["rmse_mm"], run.log["y_m"][:3], sorted(run.log)[:6])
df = run.to_dataframe()                     # indexed by t_s
df[["y_ref_m", "y_m"]].head()

# %% The same with changes to the profile: `set` takes a mapping (or (key, value) pairs), as --set does.
heavy = simulate_in_memory("3sd-t", ctrl="backstepping", traj="sine-1hz", duration=2.0,
                           set={"load.moving_mass": "2.3 kg", "gas.supply_pressure": "5.5 barg"})
print(heavy.metrics["rmse_mm"], heavy.profile["system"]["load"]["moving_mass"])

# %% A study: a grid over the plant's payload (plant only: the controller keeps its model).
study = parse({
    "name": "payload-sweep",
    "controllers": ["inverse-dynamics", "backstepping"],
    "trajectories": ["sine-1hz"],
    "sensors": ["full"],
    "duration": 2.0,
    "grid": {"load.moving_mass": {"values": ["1.0 kg", "1.532 kg", "2.0 kg", "2.5 kg"], "applies": "plant"}},
}, "notebook")
result = run_study(study, out=Path("runs/notebook-sweep"), executor="local")   # Path or str
rows = result.to_dataframe()
rows.pivot_table(index="param:load.moving_mass", columns="controller", values="rmse_mm")

# %% Any run of the study, read back from its folder.
first = load_run(rows.loc[0, "folder"])
first.metrics["controller"], first.profile["system"]["backend"]["sim"]["plant"]

# %% Your own figure (pyplot is yours to configure).
import matplotlib.pyplot as plt

fig, ax = plt.subplots()
for folder, label in zip(rows["folder"], rows["scenario"] + " " + rows["controller"]):
    r = load_run(folder)
    ax.plot(r.log["t_s"], (r.log["y_ref_m"] - r.log["y_true_m"]) * 1e3, lw=0.8, label=label)
ax.set_xlabel("t [s]"); ax.set_ylabel("error [mm]"); ax.legend(fontsize=7)
