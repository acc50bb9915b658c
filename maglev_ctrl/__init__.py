"""maglev_ctrl: control design around the plant of an EMS maglev vehicle on flexible girders.

Pieces (one module each): :mod:`~maglev_ctrl.parameters` (validated SI data, the paper
preset), :mod:`~maglev_ctrl.model` (the one CasADi model), :mod:`~maglev_ctrl.aero` (eq 13
tables), :mod:`~maglev_ctrl.irregularity` (eq 14 profiles), :mod:`~maglev_ctrl.integrate`
(Newmark-consistent collocation and the IDAS reference), :mod:`~maglev_ctrl.verify`
(closed-form checks), :mod:`~maglev_ctrl.cli` (the ``maglev-ctrl`` command).
"""

__version__ = "0.1.0"
