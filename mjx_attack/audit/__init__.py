"""One policy's audit: how much, how often and through which joints an attack makes it fail.

:mod:`~mjx_attack.audit.significance` holds its paired t-test, which the run
CLI also reports. This package's ``__init__`` imports nothing heavy.
"""
