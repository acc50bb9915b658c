"""The paper's "Numerical examples", through the package API.

A maglev vehicle (Table 2) crosses 12 simple spans (Table 1, 300 m) at constant speeds from
100 to 700 km/h in 5 km/h steps; the rail carries the eq 14 irregularity (Fig. 5); the on-board
PI controller is tuned by Ziegler-Nichols (Table 3, here re-derived on a consistent model);
the time step is 1 ms; the study runs 8 irregularity seeds per speed. Fig. 6: a_v,max of
the car body (eq 15) against speed; Fig. 7: the
midspan a_max of the departure girder; both with and without aerodynamic forces.

    python studies/paper_numerical_examples.py [OUT]       (default out/paper)
"""

import sys

from maglev_ctrl import paper, paper_study

out = sys.argv[1] if len(sys.argv) > 1 else "out/paper"

# Tables 1-3 with the unit errata applied; what the paper does not give has defaults.
params = paper()

# Tune, sweep 8 irregularity seeds, draw Figs. 5-7 (ensemble mean, 5-95 % band) and check
# the claims on the ensemble (95 % t-intervals of the per-seed paired ratios).
result = paper_study(params, out, seeds=8)

for verdict in result.verdicts:
    print(f"claim {verdict['claim']}: {verdict['state']} -- {verdict['evidence']}")
print(f"report: {out}/report.md")
