#!/usr/bin/env bash
# Line coverage of the committed corpora, per fuzz target:
#
#     fuzz/coverage.sh [TARGET...]     (default: all four)
#
# `cargo +nightly fuzz coverage` builds each target with source-based
# coverage (-Cinstrument-coverage; a build of its own under
# fuzz/target/*/coverage), runs every input of fuzz/corpus/<target>/ once
# and merges the profile; llvm-cov (rustup's llvm-tools component of the
# nightly toolchain) reports it over the crate's own sources (src/), not
# the dependencies or the fuzz harness. Prints each target's line, region
# and function coverage over the files it reaches, and keeps the full
# per-file report in fuzz/coverage/<target>/report.txt.
set -euo pipefail
cd "$(dirname "$0")"
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(ardrone_codecs config_loaders mavlink_input router_signing)
sysroot=$(rustc +nightly --print sysroot)
llvm_cov="$sysroot/lib/rustlib/x86_64-unknown-linux-gnu/bin/llvm-cov"
[ -x "$llvm_cov" ] || { echo "no llvm-cov: rustup component add --toolchain nightly llvm-tools" >&2; exit 1; }
src=$(cd .. && pwd)/src
for t in "${targets[@]}"; do
    nice -n 15 cargo +nightly fuzz coverage -O -a "$t" "corpus/$t" >"target/coverage-$t.log" 2>&1 \
        || { echo "$t: coverage run failed (see fuzz/target/coverage-$t.log)" >&2; exit 1; }
    bin=target/x86_64-unknown-linux-gnu/coverage/x86_64-unknown-linux-gnu/release/$t
    profile=coverage/$t/coverage.profdata
    # Only the crate's sources: everything whose path is not under src/.
    "$llvm_cov" report "$bin" -instr-profile="$profile" -ignore-filename-regex="^(?!$src/)" \
        >"coverage/$t/report.txt" 2>/dev/null \
        || "$llvm_cov" report "$bin" -instr-profile="$profile" \
            -ignore-filename-regex='(/\.cargo/|/rustc/|/fuzz/fuzz_targets/|/\.rustup/)' >"coverage/$t/report.txt"
    total=$(grep '^TOTAL' "coverage/$t/report.txt")
    files=$(grep -c "^$src/\|^/.*src/" "coverage/$t/report.txt" || true)
    # TOTAL columns: regions missed cover, functions missed executed, lines missed cover, branches...
    read -r _ regions _ rcov funcs _ fcov lines _ lcov _ <<<"$total"
    echo "$t: lines $lcov of $lines, regions $rcov of $regions, functions $fcov of $funcs, over $files files of src/ ($(ls "corpus/$t" | wc -l) inputs)"
done
