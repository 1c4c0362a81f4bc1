#!/usr/bin/env bash
# Long fuzz runs, one target at a time (the machine is shared), each to
# RUNS inputs or SECONDS of wall time, whichever comes first:
#
#     fuzz/run.sh [SECONDS] [RUNS] [TARGET...]     (defaults: 3600 10000000, every target in fuzz_targets/)
#
# Builds with cargo-fuzz, or cargo's own build with its flags when it is
# not installed (nightly; no sanitizer: the fuzzed code is safe
# Rust, and without ASan each input runs several times faster; debug
# assertions and overflow checks on), grows fuzz/corpus/<target>/, keeps the
# libFuzzer log in fuzz/target/logs/<target>.log and prints inputs, exec/s and
# cov/ft per target. A crash stops that target's run and is saved under
# fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")"
seconds=${1:-3600}
runs=${2:-10000000}
shift $(( $# > 2 ? 2 : $# ))
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    for f in fuzz_targets/*.rs; do targets+=("$(basename "$f" .rs)"); done
fi
# NO_BUILD=1: run the binaries already built (a chain of runs that must not
# rebuild between targets).
# Without cargo-fuzz, the same build by cargo itself: the flags
# `cargo fuzz build -O -a -s none` passes (coverage instrumentation for
# libFuzzer, debug assertions, overflow checks; --target keeps them off the
# build scripts).
if [ -z "${NO_BUILD:-}" ]; then
    for t in "${targets[@]}"; do
        if cargo +nightly fuzz --version >/dev/null 2>&1; then
            cargo +nightly fuzz build -O -a -s none "$t" >/dev/null
        else
            RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cllvm-args=-sanitizer-coverage-stack-depth \
-Cdebug-assertions -Coverflow_checks" \
                cargo +nightly build --release --target x86_64-unknown-linux-gnu --bin "$t" >/dev/null
        fi
    done
fi
bin=target/x86_64-unknown-linux-gnu/release
logs=target/logs
mkdir -p "$logs"
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t" "artifacts/$t"
    # The shipped config files run to 9 kB; datagrams and navdata fit in 4 kB.
    case $t in config_loaders) max_len=10000 ;; *) max_len=4096 ;; esac
    start=$(date +%s)
    nice -n 15 "$bin/$t" "corpus/$t" -artifact_prefix="artifacts/$t/" -max_len=$max_len \
        -runs="$runs" -max_total_time="$seconds" -rss_limit_mb=2048 -print_final_stats=1 \
        >"$logs/$t.log" 2>&1 || echo "$t: exit $? (see fuzz/$logs/$t.log)"
    end=$(date +%s)
    inputs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$logs/$t.log")
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$logs/$t.log")
    last=$(grep -E '^#[0-9]+' "$logs/$t.log" | tail -1)
    cov=$(sed -n 's/.* cov: \([0-9]*\) .*/\1/p' <<<"$last")
    ft=$(sed -n 's/.* ft: \([0-9]*\) .*/\1/p' <<<"$last")
    echo "$t: inputs $inputs, exec/s $rate, cov $cov, ft $ft, $((end - start)) s, corpus $(ls "corpus/$t" | wc -l) files"
done
