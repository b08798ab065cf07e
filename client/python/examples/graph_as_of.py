"""Every task of a server, and each task's graph at its first version and now.

    SEESWITCH_TOKEN=... python examples/graph_as_of.py 127.0.0.1:50051 [--ca certs/ca.pem]
"""

import argparse
import os

import seeswitch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("address", help="host:port of `seeswitch serve`")
    p.add_argument("--ca", help="PEM of the CA that signed the server's certificate (TLS)")
    a = p.parse_args()
    ca = open(a.ca, "rb").read() if a.ca else None
    with seeswitch.Client(a.address, os.environ["SEESWITCH_TOKEN"], ca_pem=ca) as c:
        for t in c.list_tasks():
            first, now = c.graph(t.task, version=1), c.graph(t.task)
            print(f"{t.task}: v{now.version}, {len(now.parts)} parts, {len(now.decision_states)} decision states "
                  f"(v1: {len(first.parts)} part)")
            for d in now.decision_states:
                print(f"  {d.id} at t={d.t}, window {d.t}..{d.t + d.window}: {d.incoming} -> {', '.join(d.successors)}")


if __name__ == "__main__":
    main()
