#!/usr/bin/env bash
# Runs every cargo-fuzz target for a while: `.ci/fuzz.sh [SECONDS per target, default 5]`.
# libFuzzer needs `-Zsanitizer=fuzzer`: a nightly toolchain if there is one, else the stable
# one with RUSTC_BOOTSTRAP=1 (no other toolchain can be fetched here). cargo-fuzz comes from
# crates.io. Findings land in fuzz/artifacts/<target>/; add the input to fuzz/corpus/<target>/
# once fixed, so `cargo test` replays it from then on.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
seconds="${1:-5}"
command -v cargo-fuzz >/dev/null || cargo install --locked cargo-fuzz >&2
if rustup run nightly rustc --version >/dev/null 2>&1; then
  toolchain=(+nightly)
else
  toolchain=()
  export RUSTC_BOOTSTRAP=1
fi
for target in $(cargo "${toolchain[@]}" fuzz list); do
  echo "== fuzz $target (${seconds}s)"
  # The corpus dir is copied: libFuzzer writes new inputs into its first corpus argument.
  work="$(mktemp -d)"
  cp corpus/"$target"/* "$work"/
  cargo "${toolchain[@]}" fuzz run "$target" "$work" -- -max_total_time="$seconds" -rss_limit_mb=2048
  rm -rf "$work"
done
