"""Monte Carlo campaigns: dispersed trials of a scenario, baseline controllers side by side.

``dispersions`` (distributions on scenario keys), ``trial`` (a trial's spec and result, the
scalar reference engine), ``batch`` (the vectorized ``core`` engine), ``baselines``
(``known_inertia`` and Basilisk's ``mrpFeedback`` law).
"""
