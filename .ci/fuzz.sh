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
# --dev: the dev profile of fuzz/Cargo.toml, which optimises only libFuzzer and the crates the
# decoders run (debug assertions on). cargo-fuzz's default release build (every crate at -O3
# in one codegen unit) took a third longer cold on a 2-core machine for about as many runs
# per second (docs/performance.md, "Fuzzing in CI"). Every target is built in one cargo call, so their shared
# dependencies build once; each `run` then finds its binary fresh.
build=(--dev)
# Optimised crates instantiate generic functions themselves rather than calling the
# unoptimised copies their dependencies export (see fuzz/Cargo.toml).
export RUSTFLAGS="-Zshare-generics=n${RUSTFLAGS:+ $RUSTFLAGS}"
echo "== fuzz build (${build[*]})"
cargo "${toolchain[@]}" fuzz build "${build[@]}"
for target in $(cargo "${toolchain[@]}" fuzz list); do
  echo "== fuzz $target (${seconds}s)"
  # The corpus dir is copied: libFuzzer writes new inputs into its first corpus argument.
  work="$(mktemp -d)"
  cp corpus/"$target"/* "$work"/
  cargo "${toolchain[@]}" fuzz run "${build[@]}" "$target" "$work" -- \
    -max_total_time="$seconds" -rss_limit_mb=2048
  rm -rf "$work"
done
