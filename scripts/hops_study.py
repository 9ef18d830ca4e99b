"""How alike a map's images look by their distance in the place graph, and the neighbourhood
radius the default picks from it (``voting.hops = -1``) at several factors.

Run: python scripts/hops_study.py DB MAP [MAP ...]; prints JSON, one object per map.
"""

from __future__ import annotations

import argparse
import json

from visloc.methods import configure
from visloc.store import MapStore

FACTORS = (1.5, 2.0, 2.5, 3.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("db")
    parser.add_argument("maps", nargs="+")
    args = parser.parse_args()
    found = []
    with MapStore.open(args.db) as store:
        for name in args.maps:
            localizer = configure("visloc").create()
            localizer.prepare(store.load_map(name, features="lazy"))
            likeness = localizer.likeness
            row = {"map": name, "hops": localizer.hops, "likeness": None}
            if likeness is not None:
                row["likeness"] = {
                    "far": round(likeness.far, 4),
                    "by_hops": [round(v, 4) for v in likeness.by_hops],
                    "times_far": [round(v / likeness.far, 2) for v in likeness.by_hops],
                    "hops_at_factor": {f: likeness.radius(f) for f in FACTORS},
                }
            found.append(row)
            localizer.close()
    print(json.dumps(found, indent=1))


if __name__ == "__main__":
    main()
