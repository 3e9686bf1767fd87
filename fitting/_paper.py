"""Published numbers of the paper used as references."""

from __future__ import annotations

from fitting._gains import SwitchedGains

__all__ = ["PAPER_TABLE_II", "TABLE_II_TOLERANCE"]

#: Table II of the paper: (14) fitted to u* of unconstrained J2, delta = 0, qdot0 = ±0.9, for the
#: rows the paper gives (200, 300, 500 and 600 are withheld for a held-out check).
PAPER_TABLE_II: dict[int, SwitchedGains] = {
    0: SwitchedGains(K1=110.0682, D1=25.096, K2=110.0682, D2=25.096),
    100: SwitchedGains(K1=115.088, D1=10.36, K2=76.86, D2=18.67),
    400: SwitchedGains(K1=110.51, D1=9.94, K2=61.25, D2=9.222),
    700: SwitchedGains(K1=108.76, D1=9.902, K2=58.118, D2=5.865),
}

#: Relative tolerance of each Table II entry of the reproduction against the paper's, the
#: acceptance criterion of the comparison: D2 is the weakest-determined gain (phase 2 is
#: dominated by K2 q).
TABLE_II_TOLERANCE: dict[str, float] = {"K1": 0.01, "D1": 0.02, "K2": 0.03, "D2": 0.10}
