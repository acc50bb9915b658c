"""How many girder modes per span do the verdicts need? (docs/model.md, section 9)

For 2-7 modes per span: the Z-N loop over a girder at standstill (mass-proportional damping
and 2 % modal damping), the margins on the approach, and the Fig. 6 / Fig. 7 maxima at
300, 500, 700 km/h with dt = 0.0625 ms (fine enough for the 318 Hz of mode 7).

    python studies/modal_convergence.py [OUT]      (default out/modal_convergence)
"""

import json
import sys
from pathlib import Path

from maglev_ctrl import modal_convergence_study, paper

out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/modal_convergence")
out.mkdir(parents=True, exist_ok=True)

rows = modal_convergence_study(paper(), progress=print)

(out / "modal_convergence.json").write_text(json.dumps(rows, indent=2) + "\n")
for r in rows:
    print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})
