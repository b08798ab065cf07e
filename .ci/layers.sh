#!/usr/bin/env bash
# The layers, enforced: each crate's normal dependencies (what it compiles against, its
# features on) must not include what its layer keeps out. Fails naming the crate and the
# dependency that crept in.
set -euo pipefail
cd "$(dirname "$0")/.."
forbid() { # crate, then the crates it must not depend on
  local crate=$1; shift
  local tree
  tree=$(cargo tree --locked -p "$crate" --all-features -e normal --prefix none --format '{p}' | awk '{print $1}' | sort -u)
  for dep in "$@"; do
    if grep -qx "$dep" <<<"$tree"; then
      echo "layers: $crate depends on $dep (cargo tree -p $crate -i $dep shows how)" >&2
      exit 1
    fi
  done
  echo "ok   $crate: none of $*"
}
# The domain: no transport, storage, model runtime or image codec.
forbid seeswitch-domain tonic prost sled ort image seeswitch-store seeswitch-switcher
# The Switcher knows nothing of task graphs, stores or transport.
forbid seeswitch-switcher seeswitch-domain seeswitch-store tonic sled
# The store knows nothing of the domain or the Switcher.
forbid seeswitch-store seeswitch-domain seeswitch-switcher ort image
# A backend of the store is a store: nothing of the domain, the Switcher or another backend.
forbid seeswitch-store-nats seeswitch-domain seeswitch-switcher ort image
forbid seeswitch-store-log seeswitch-domain seeswitch-switcher ort image seeswitch-store-nats
# The service never links the research code.
forbid seeswitch-server seeswitch-lab plotters rusqlite
# The console is a front end of the service, never of the research code.
forbid seeswitch-console seeswitch-lab plotters rusqlite
