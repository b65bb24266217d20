"""Experiments: configs, run folders, training runs, evaluation, reports, pictures, the demo.

Modules (each one job; the CLI in :mod:`mlprl.cli` is a thin layer over them):

- ``config``: the YAML + pydantic experiment config, strict validation, ``--set`` overrides.
- ``envs``: env registry (config ``env`` section -> per-level env factories, task suites).
- ``methodcfg``: experiment config -> :class:`mlprl.rl.api.MethodConfig` (wall budgets per stage).
- ``runfolder``: run-folder layout, atomic files, ``metrics.csv``, the checkpoint store.
- ``costs``: per-level simulation cost meter around the training envs.
- ``runner``: a training run end to end (create / resume / train / checkpoint / evaluate).
- ``progress``: rich progress bar or plain log lines.
- ``metrics``, ``evaluate``: Table II metrics and the task-suite evaluation.
- ``report``, ``plots``, ``render``: report.md (Tables II, III, cost split), Figs. 1, 3, 4, GIFs.
- ``demo``: the main job (measure, plan equal wall-time budgets, train concurrently, report).
- ``machine``: the machine description named in reports.
"""
