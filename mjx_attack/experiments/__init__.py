"""The units every experiment is made of, beside :mod:`mjx_attack.job`: the ε sweep, the method comparison
(alone or as lanes of one batch), the fresh re-score, the joint attribution and the transfer, at the sizes of
:class:`~mjx_attack.experiments.sizes.RobotScale`, and the figures drawn from their results. The workflows
(:mod:`mjx_attack.reproduce`, :mod:`mjx_attack.audit`, :mod:`mjx_attack.harden`) compose them; none imports
another. The ε sweep's search is one function, :func:`~mjx_attack.experiments.searches.sweep_search`, which the
hardening's attacks run at their own sizes.
"""
