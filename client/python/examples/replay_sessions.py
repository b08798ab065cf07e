"""What a later teaching would have changed: every session of a task replayed as of a graph
version (default: the latest), the sessions that would now branch differently first.

    SEESWITCH_TOKEN=... python examples/replay_sessions.py 127.0.0.1:50051 peg [--as-of 9] [--ca certs/ca.pem]
"""

import argparse
import os

import seeswitch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("address", help="host:port of `seeswitch serve`")
    p.add_argument("task")
    p.add_argument("--as-of", type=int, help="graph version to decide with (default: the latest)")
    p.add_argument("--ca", help="PEM of the CA that signed the server's certificate (TLS)")
    a = p.parse_args()
    ca = open(a.ca, "rb").read() if a.ca else None
    with seeswitch.Client(a.address, os.environ["SEESWITCH_TOKEN"], ca_pem=ca) as c:
        version = a.as_of if a.as_of is not None else c.graph(a.task).version
        replays = [c.replay(s.session, as_of_version=version) for s in c.sessions(task=a.task)]
    for r in sorted(replays, key=lambda r: not r.summary.course_changed):
        s = r.summary
        print(f"{s.session} (ran v{s.recorded_version}, as of v{s.as_of_version}): "
              f"{s.changed_decisions}/{s.steps} decisions change, max score difference {s.max_score_diff:.3f}")
        if s.course_changed:
            print(f"  then: {', '.join(s.recorded_course) or 'straight through'}")
            print(f"  now:  {', '.join(s.replayed_course) or 'straight through'}")


if __name__ == "__main__":
    main()
