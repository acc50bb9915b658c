"""Table 3, re-derived: linearise about h0, find K_cr and T_cr, apply Z-N PI, verify.

    python studies/tuning_sheet.py [OUT]       (default out/tune)
"""

import sys

from maglev_ctrl import paper, tune, write_tuning_sheet

out = sys.argv[1] if len(sys.argv) > 1 else "out/tune"

# The plant at standstill on the rigid approach; all 8 magnets share one gain.
tuning = tune(paper(), rule="zn-pi", speed_kmh=0.0, at="approach")
write_tuning_sheet(tuning, out)

up = tuning.ultimate
print(f"K_cr = {up.K_cr:.4g} V m/A, T_cr = {up.T_cr * 1e3:.3g} ms; "
      f"Kp = {tuning.gains['kp']:.4g}, Ki = {tuning.gains['ki']:.4g}")
print(f"sheet: {out}/zn_report.md")
