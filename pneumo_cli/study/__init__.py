"""Studies: many simulations over scenarios, controllers, gain sets, trajectories, sensor modes and
noise seeds, tabled the way the thesis's chapter 5 tables them.

    >>> from pneumo_cli.study import run_study
    >>> result = run_study("payload", out="runs/payload", executor="local:2", repetitions=1)
    >>> print(result.text()); df = result.to_dataframe()
"""

from pneumo_cli.study.builtin import names
from pneumo_cli.study.model import StudyDefinition, parse
from pneumo_cli.study.runner import StudyResult, load, run_study

__all__ = ["StudyDefinition", "StudyResult", "load", "names", "parse", "run_study"]
