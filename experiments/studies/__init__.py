"""Studies run as scripts (``python -m mybot.experiments.studies.NAME``), outside the ``mybot``
command; each prints its options with ``--help``:

- ``w3_sweep``: the torque-change / final-error trade-off as W3 varies,
- ``compare``: SB3 agents, from scratch and warm-started, against the DDP optimum,
- ``scaling``: the distilled policy's test ratio against the number of expert episodes,
- ``scratch``: the from-scratch RL baseline on the reach family, scored as it learns,
- ``demonstrations``: DDP-expert demonstrations, as npz sets or local Minari datasets,
- ``robustness``: the DDP expert and the learned policy on perturbed plants, against each
  plant's own optimum,
- ``seed_spread``: a learning recipe run over several training seeds, its validation and test
  scores' mean and IQM with stratified bootstrap confidence intervals.
"""
