"""Numerical examples: stability margins and critical speeds of the EMS levitation loop under
steady aerodynamic load (the failure modes of Wu, Zeng, Gao, Lai, Appl. Math. Modelling 2021).

The vehicle of the paper preset (Tables 1-3, the Z-N gains Kp = 56.25 V m/A, Ki = 8165 V m/(A s),
the gap feedback and the 2 ms loop delay) runs on the rigid approach at 0-1000 km/h under the
shipped, illustrative aerodynamic table.

Example 1. Gain, phase and delay margins, peak sensitivity and closed-loop eigenvalues against
           speed, with and without the aerodynamic load.
Example 2. The critical speeds: eigenvalue crossings and lock-up in 0-1000 km/h, then 0-2000.
Example 3. Their sensitivity to the unknown aerodynamic table: the first critical speed over
           the aero scale and a factor on the gains, for the table as given and with the lift
           reversed.
Example 4. Each failure mode made to appear on purpose, located and verified by nonlinear runs.
Example 5. The operating point on a girder's midspan.

    python studies/margin_study.py [OUT] [--quick]        (default out/margin_study)

The method and the findings are in docs/stability.md; OUT/summary.md lists the numbers.
"""

import sys

from maglev_ctrl import margin_study, paper

args = [a for a in sys.argv[1:] if not a.startswith("--")]
out = args[0] if args else "out/margin_study"

# Tables 1-3 with the unit errata applied; the aerodynamic table is the illustrative one.
params = paper()

# Examples 1-5: margins, critical speeds (verified), sensitivity map, synthetic cases, midspan.
summary = margin_study(params, out, quick="--quick" in sys.argv)

for row in summary["preset_margins"]:
    print(f"{row['speed_kmh']:6.0f} km/h: gain margins {row['gm_lower']:.4f} / {row['gm_upper']:.4f}, "
          f"phase margin {row['pm_deg']:.2f} deg, delay margin {row['delay_margin_s'] * 1e3:.3f} ms, "
          f"Ms {row['ms']:.3f}")
for cs in summary["preset_critical_to_2000"] or [{"speed_kmh": float("nan"), "kind": "none"}]:
    print(f"critical speed (0-2000 km/h): {cs['speed_kmh']:.1f} km/h, {cs['kind']}")
print(f"report: {out}/preset/stability_report.md; numbers: {out}/summary.md")
