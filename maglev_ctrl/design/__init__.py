"""Control design on the one model: linearisation (python-control systems), the loop and its
controller, the ultimate-gain crossings and tuning rules, the margins, the tuning workflow
and the tuning sheet. Imports ``physics``, ``solvers`` and the base modules only."""
