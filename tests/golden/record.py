"""Record the paper profile's golden summaries on this kind of machine, from commit 05dc5aa.

Run it from a checkout of 05dc5aa (the field before profiles) with that checkout installed:

    git worktree add /tmp/apfnav-05dc5aa 05dc5aa && cd /tmp/apfnav-05dc5aa
    python3 -m venv .venv && .venv/bin/pip install -q -e .
    .venv/bin/python /path/to/apfnav/tests/golden/record.py "a line saying which machine"

It appends a record to the golden file beside this script (the keys and fields of the first one), unless
the runs here equal a record already there. Only APIs that 05dc5aa has are used.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, ".")  # the checkout's tests.envelope

from apfnav.common.scenario import load_scenario
from apfnav.services.graph import GraphSettings, run_in_process
from tests.envelope import motion_of

GOLDEN = Path(__file__).with_name("paper_profile_summaries.json")


def main() -> int:
    golden = json.loads(GOLDEN.read_text())
    fields = golden["records"][0]["summaries"]
    here = {}
    for key, want in fields.items():
        name, mode = key.split("/")
        now = motion_of(run_in_process(load_scenario(name), GraphSettings(obstacles=mode)))
        here[key] = {field: now[field] for field in want}
    if any(record["summaries"] == here for record in golden["records"]):
        print("this machine reproduces a record already there: nothing to add")
        return 0
    golden["records"].append({"machine": " ".join(sys.argv[1:]) or "unnamed", "summaries": here})
    GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"added a record for this machine to {GOLDEN}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
