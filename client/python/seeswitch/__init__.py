"""Python client of the See & Switch service (`seeswitch serve`).

The gRPC stubs under `seeswitch.v1` are generated from `proto/proto/seeswitch/v1/*.proto` by
grpcio-tools when the package is built (`.ci/setup.sh` does it into `.deps/pyclient`);
`seeswitch.Client` is the thin typed wrapper most callers need.
"""

from seeswitch.client import AuditEntry, Client, SessionEvent

__all__ = ["AuditEntry", "Client", "SessionEvent"]
