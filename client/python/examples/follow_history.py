"""Who taught what: a task's history so far, then each new event as it is appended.

    SEESWITCH_TOKEN=... python examples/follow_history.py 127.0.0.1:50051 --task peg-pick
"""

import argparse
import datetime
import os

import seeswitch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("address", help="host:port of `seeswitch serve`")
    p.add_argument("--task", default="", help="only this task's events")
    p.add_argument("--ca", help="PEM of the CA that signed the server's certificate (TLS)")
    p.add_argument("--no-follow", action="store_true", help="stop at the head")
    a = p.parse_args()
    ca = open(a.ca, "rb").read() if a.ca else None
    with seeswitch.Client(a.address, os.environ["SEESWITCH_TOKEN"], ca_pem=ca) as c:
        for e in c.history(task=a.task, follow=not a.no_follow):
            when = datetime.datetime.fromtimestamp(e.time_us / 1e6, datetime.timezone.utc)
            print(f"{when:%Y-%m-%d %H:%M:%S} {e.actor:<20} {e.modality or '-':<11} {e.task} v{e.version}: {e.what}")


if __name__ == "__main__":
    main()
