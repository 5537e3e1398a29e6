"""The hostile-input probe: runs the local and the cluster campaign and classifies every case.

A case is a malformed input (or a valid control) with what vcp should do with it: refuse it
with a message containing one of the expected keywords, or accept it. Each outcome is one of

  refused-clearly  refused (non-zero exit / gRPC error) with a message naming the problem
  accepted         exit 0 / an OK reply, for a valid control
  silent-accept    exit 0 / an OK reply for broken input
  unclear          refused, but the message lacks every expected keyword
  control-refused  a valid control was refused
  panic            "panicked" in the output, or death by a signal / exit code 101 or 134
  hang             no answer within the case's timeout
  leak             the sentinel (a string in a file outside every job) appeared in a reply
  coordinator-down the coordinator stopped answering ListJobs after the call

The script exits with 1 when any case is a panic, hang, silent acceptance, leak, or a
coordinator death.
"""

import argparse
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field

FAILURES = ("panic", "hang", "silent-accept", "leak", "coordinator-down")
CLASSES = (
    "refused-clearly",
    "accepted",
    "unclear",
    "control-refused",
) + FAILURES


@dataclass
class Outcome:
    """What one case did: `refused` (or not), the text it printed or replied, and how it ended."""

    refused: bool
    text: str
    panicked: bool = False
    hung: bool = False
    detail: str = ""


@dataclass
class Case:
    """A probe: a one-line description, what is expected, and how to run it."""

    description: str
    # "refuse": must be refused with one of `keywords` in its message; "accept": a valid
    # control; "either": a legitimate input whose acceptance or clear refusal are both right.
    expect: str
    keywords: list = field(default_factory=list)


def classify(case, outcome, sentinel):
    if sentinel and sentinel in outcome.text:
        return "leak"
    if outcome.hung:
        return "hang"
    if outcome.panicked or "panicked" in outcome.text:
        return "panic"
    if not outcome.refused:
        return "accepted" if case.expect in ("accept", "either") else "silent-accept"
    if case.expect == "accept":
        return "control-refused"
    low = outcome.text.lower()
    if case.expect == "either" and not case.keywords:
        return "refused-clearly"
    if any(k.lower() in low for k in case.keywords):
        return "refused-clearly"
    return "unclear"


class Tally:
    """Counts per class, and one printed line per case that is not as it should be."""

    def __init__(self, campaign):
        self.campaign = campaign
        self.counts = {c: 0 for c in CLASSES}
        self.cases = 0

    def record(self, case, outcome, sentinel=None, alive=True):
        cls = classify(case, outcome, sentinel)
        if not alive:
            cls = "coordinator-down"
        self.counts[cls] += 1
        self.cases += 1
        if cls not in ("refused-clearly", "accepted"):
            text = " ".join(outcome.text.split())[:300]
            print(f"[{self.campaign}] {cls}: {case.description} -- {text} {outcome.detail}".rstrip(),
                  flush=True)
        return cls

    def failed(self):
        return sum(self.counts[c] for c in FAILURES)


def print_summary(tallies):
    print()
    width = max(len(c) for c in CLASSES)
    header = f"{'class':<{width}}  " + "  ".join(f"{t.campaign:>8}" for t in tallies)
    print(header)
    print("-" * len(header))
    for c in CLASSES:
        print(f"{c:<{width}}  " + "  ".join(f"{t.counts[c]:>8}" for t in tallies))
    print("-" * len(header))
    print(f"{'cases':<{width}}  " + "  ".join(f"{t.cases:>8}" for t in tallies))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--vcp", required=True, help="the vcp binary")
    parser.add_argument("--repo", required=True, help="the vcp checkout (examples, assets, proto)")
    parser.add_argument("--stubs", help="directory of vcp_pb2*.py (the cluster campaign)")
    parser.add_argument("--only", choices=("local", "cluster"), help="run one campaign")
    parser.add_argument("--keep", action="store_true", help="keep the scratch directory")
    args = parser.parse_args()

    scratch = tempfile.mkdtemp(prefix="vcp-probe-")
    tallies = []
    try:
        if args.only in (None, "local"):
            import local_campaign

            tally = Tally("local")
            local_campaign.run(args.vcp, args.repo, os.path.join(scratch, "local"), tally)
            tallies.append(tally)
        if args.only in (None, "cluster"):
            sys.path.insert(0, args.stubs)
            import cluster_campaign

            tally = Tally("cluster")
            cluster_campaign.run(args.vcp, args.repo, os.path.join(scratch, "cluster"), tally)
            tallies.append(tally)
    finally:
        if args.keep:
            print(f"scratch files in {scratch}", file=sys.stderr)
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    print_summary(tallies)
    failed = sum(t.failed() for t in tallies)
    if failed:
        print(f"\n{failed} cases are panics, hangs, silent acceptances, leaks or coordinator deaths")
        sys.exit(1)


if __name__ == "__main__":
    main()
