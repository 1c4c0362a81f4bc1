#!/usr/bin/env bash
# Line coverage of the committed corpora, per fuzz target:
#
#     fuzz/coverage.sh [TARGET...]     (default: all four)
#
# `cargo +nightly fuzz coverage` builds each target with source-based
# coverage (-Cinstrument-coverage; a build of its own under
# fuzz/target/*/coverage), runs every input of fuzz/corpus/<target>/ once
# and merges the profile; llvm-cov (rustup's llvm-tools component of the
# nightly toolchain) reports it over the crate's own sources, not the
# dependencies or the fuzz harness: once over all of src/ (most of which no
# target calls: the CLI, the web view, plots), once over the code the
# target is for (`own` below). Prints line and function coverage of both,
# and keeps the per-file reports in fuzz/coverage/<target>/.
set -euo pipefail
cd "$(dirname "$0")"
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(ardrone_codecs config_loaders mavlink_input router_signing)
sysroot=$(rustc +nightly --print sysroot)
llvm_cov="$sysroot/lib/rustlib/x86_64-unknown-linux-gnu/bin/llvm-cov"
[ -x "$llvm_cov" ] || { echo "no llvm-cov: rustup component add --toolchain nightly llvm-tools" >&2; exit 1; }
src=$(cd .. && pwd)/src
# The code each target is for.
own() {
    case $1 in
        ardrone_codecs) echo "$src/codec/ardrone" ;;
        config_loaders) echo "$src/config $src/mission $src/sitl/faults.rs $src/sweep.rs" ;;
        mavlink_input) echo "$src/codec/mavlink.rs $src/backend/mavlink $src/sitl/mavlink" ;;
        router_signing) echo "$src/ground" ;;
        router_allowlist) echo "$src/ground/router.rs $src/ground/allowlist.rs $src/ground/refusals.rs $src/codec/targets.rs" ;;
        tcp_endpoint) echo "$src/ground/tcp.rs" ;;
    esac
}
# "lines A% of N, functions B% of M" from a report's TOTAL row.
total() {
    read -r _ _ _ _ funcs _ fcov lines _ lcov _ < <(grep '^TOTAL' "$1")
    echo "lines $lcov of $lines, functions $fcov of $funcs"
}
for t in "${targets[@]}"; do
    nice -n 15 cargo +nightly fuzz coverage -O -a "$t" "corpus/$t" >"target/coverage-$t.log" 2>&1 \
        || { echo "$t: coverage run failed (see fuzz/target/coverage-$t.log)" >&2; exit 1; }
    bin=target/x86_64-unknown-linux-gnu/coverage/x86_64-unknown-linux-gnu/release/$t
    profile=coverage/$t/coverage.profdata
    "$llvm_cov" report "$bin" -instr-profile="$profile" "$src" >"coverage/$t/src.txt"
    # shellcheck disable=SC2046 # the list is paths without spaces
    "$llvm_cov" report "$bin" -instr-profile="$profile" $(own "$t") >"coverage/$t/own.txt"
    echo "$t ($(ls "corpus/$t" | wc -l) inputs): its own code ($(own "$t" | sed "s|$src/|src/|g")): $(total "coverage/$t/own.txt"); all of src/: $(total "coverage/$t/src.txt")"
done
