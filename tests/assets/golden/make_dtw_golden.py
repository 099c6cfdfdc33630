"""Generate tests/assets/golden/dtw_python.pt: dtw-python's costs, cost matrices and paths on random pairs.

Run once with the bench extras installed (dtw-python): ``python tests/assets/golden/make_dtw_golden.py``.
CI only reads the .pt file. Patterns: symmetric2, symmetric1, asymmetric with both ends fixed, and
asymmetric with open_begin / open_end (dtw-python frees those along the reference, i.e. our
``along="reference"``; it refuses them for the symmetric patterns).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from dtw import dtw as dtw_python

OUT = Path(__file__).with_name("dtw_python.pt")
CASES = [
    ("symmetric2", False, False),
    ("symmetric1", False, False),
    ("asymmetric", False, False),
    ("asymmetric", True, False),
    ("asymmetric", False, True),
    ("asymmetric", True, True),
]


def main() -> None:
    rng = np.random.default_rng(20261213)
    records = []
    for pattern, open_begin, open_end in CASES:
        for _ in range(4):
            tq = int(rng.integers(5, 14))
            tr = int(rng.integers(5, 14))
            if pattern == "asymmetric" and not open_begin:
                tr = min(tr, 2 * tq - 1)  # asymmetric needs Tr <= 2 Tq - 1 to reach the corner
            if pattern == "asymmetric" and open_begin:
                tq = min(tq, tr)  # a subsequence query (open begin) should not exceed the reference much
            dim = int(rng.integers(1, 4))
            q = rng.normal(size=(tq, dim))
            r = rng.normal(size=(tr, dim))
            a = dtw_python(q, r, dist_method="sqeuclidean", step_pattern=pattern, keep_internals=True,
                           open_begin=open_begin, open_end=open_end,
                           distance_only=False)
            records.append(dict(
                pattern=pattern, open_begin=open_begin, open_end=open_end,
                query=torch.from_numpy(q), reference=torch.from_numpy(r),
                distance=float(a.distance),
                cost_matrix=torch.from_numpy(np.asarray(a.costMatrix, dtype=np.float64)),
                index1=torch.from_numpy(np.asarray(a.index1, dtype=np.int64)),
                index2=torch.from_numpy(np.asarray(a.index2, dtype=np.int64)),
            ))
    tmp = OUT.with_suffix(".tmp")
    torch.save(records, tmp)
    os.replace(tmp, OUT)
    print(f"wrote {len(records)} cases to {OUT}")


if __name__ == "__main__":
    main()
