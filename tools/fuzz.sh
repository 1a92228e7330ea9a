#!/usr/bin/env bash
# Fuzzes every decoder of untrusted bytes with cargo-fuzz (libFuzzer + AddressSanitizer, nightly),
# then minimises each corpus in place (fuzz/corpus/<target>, committed).
#   tools/fuzz.sh [RUNS] [TARGET...]     RUNS per target (default 1000000); all targets by default
# Needs the nightly toolchain (present on these machines) and installs cargo-fuzz from crates.io.
# The first build compiles loopd and its dependencies with sanitizer coverage (long on 2 cores);
# it uses its own target directory ($LOOPD_FUZZ_TARGET_DIR, default ~/.cache/loopd/fuzz-target).
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS="${1:-1000000}"
shift || true
command -v cargo-fuzz >/dev/null || cargo install --locked cargo-fuzz
export CARGO_TARGET_DIR="${LOOPD_FUZZ_TARGET_DIR:-$HOME/.cache/loopd/fuzz-target}"
TARGETS=("$@")
if [ ${#TARGETS[@]} -eq 0 ]; then
  mapfile -t TARGETS < <(cargo +nightly fuzz list)
fi
for t in "${TARGETS[@]}"; do
  echo "== $t: $RUNS runs"
  # -rss_limit_mb and -malloc_limit_mb turn an unbounded allocation into a reported crash.
  mkdir -p fuzz/artifacts
  log="fuzz/artifacts/$t.log"
  if ! cargo +nightly fuzz run "$t" -- -runs="$RUNS" -rss_limit_mb=2048 -malloc_limit_mb=1024 \
      -max_len=262144 -timeout=10 -print_final_stats=1 >"$log" 2>&1; then
    tail -40 "$log"
    echo "FAILED: $t (inputs that crash are in fuzz/artifacts/$t/)" >&2
    exit 1
  fi
  grep -E "stat::number_of_executed_units|stat::peak_rss_mb|Done [0-9]+ runs" "$log" | sed 's/^/   /'
  cargo +nightly fuzz cmin "$t" >/dev/null 2>&1
  echo "   corpus: $(ls "fuzz/corpus/$t" | wc -l) inputs after cmin"
done
