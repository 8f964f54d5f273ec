"""One policy's audit in one command: how much, how often and through which joints an attack makes it fail.

    python -m mjx_attack.audit --env hopper --policy path/to/brax_checkpoint --physics native

Built from the experiments' units (:mod:`mjx_attack.experiments`): the ε sweep
(DE at ε = 0.1 … 0.5 as lanes of one search), fresh re-scores of every ε's
worst δ against δ = 0 on shared initial states, the joint attribution of the
ε = 0.5 attack, their figures and tables; then a paired t-test per ε
(:mod:`mjx_attack.stats`) and, for robots with a MuJoCo
model, the video. :mod:`~mjx_attack.audit.pipeline` runs it and writes
``audit.json``; :mod:`~mjx_attack.audit.report` turns that JSON into
``report.md`` with its figures.

This package's ``__init__`` imports nothing heavy.
"""
