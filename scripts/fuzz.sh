#!/usr/bin/env bash
# Fuzzes the crate's parsers with cargo-fuzz (libFuzzer), one target after the other, one job:
#   scripts/fuzz.sh [SECONDS_PER_TARGET]        (default 300)
# Targets: cdr_decode bag_reader params_file manifest (FUZZ_TARGETS="a b" picks some).
# Each starts from its kept corpus fuzz/corpus/TARGET, read-only; new inputs go to
# fuzz/target/new-corpus/TARGET (FUZZ_MERGE=1 merges them into the kept corpus afterwards).
# A dictionary fuzz/dict/TARGET.dict is used when there is one.
# Crashes, timeouts and out-of-memory inputs land in fuzz/artifacts/TARGET/. Ends with a table
# and exits 1 when anything was found. Needs the nightly toolchain; not part of CI.
set -euo pipefail
cd "$(dirname "$0")/.."

CARGO_FUZZ_VERSION=0.13.1
seconds=${1:-300}
targets=(${FUZZ_TARGETS:-cdr_decode bag_reader params_file manifest})
rss_limit_mb=2048
malloc_limit_mb=${FUZZ_MALLOC_LIMIT_MB:-512}
timeout_s=10

if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "fuzz: the nightly toolchain is needed (rustup toolchain install nightly)" >&2
  exit 2
fi
if [ "$(cargo fuzz --version 2>/dev/null | awk '{print $2}')" != "$CARGO_FUZZ_VERSION" ]; then
  echo "== cargo install cargo-fuzz $CARGO_FUZZ_VERSION"
  cargo install cargo-fuzz --locked --version "$CARGO_FUZZ_VERSION"
fi

# -a: debug assertions and overflow checks on; address sanitizer (cargo-fuzz's default).
echo "== cargo +nightly fuzz build -a"
cargo +nightly fuzz build -a

logs=fuzz/target/logs
mkdir -p "$logs"
rows=()
found_any=0
rm -f "$logs"/*.before
for t in "${targets[@]}"; do
  kept=fuzz/corpus/$t
  new=fuzz/target/new-corpus/$t
  artifacts=fuzz/artifacts/$t
  mkdir -p "$kept" "$new" "$artifacts"
  ls "$artifacts" | sort >"$logs/$t.before"
  echo "== $t: $seconds s (log: $logs/$t.log)"
  dict=()
  [ -f "fuzz/dict/$t.dict" ] && dict=(-dict="fuzz/dict/$t.dict")
  set +e
  cargo +nightly fuzz run -a "$t" "$new" "$kept" -- "${dict[@]}" \
    -max_total_time="$seconds" -timeout="$timeout_s" \
    -rss_limit_mb="$rss_limit_mb" -malloc_limit_mb="$malloc_limit_mb" \
    -print_final_stats=1 -artifact_prefix="$artifacts/" >"$logs/$t.log" 2>&1
  rc=$?
  set -e
  stat() { grep -oP "stat::$1:\s+\K[0-9]+" "$logs/$t.log" | tail -1 || true; }
  runs=$(stat number_of_executed_units)
  rate=$(stat average_exec_per_sec)
  rss=$(stat peak_rss_mb)
  took=$(grep -oP 'Done [0-9]+ runs in \K[0-9]+' "$logs/$t.log" | tail -1 || true)
  corp=$(grep -oP 'corp: \K[0-9]+/[0-9]+[a-zA-Z]*' "$logs/$t.log" | tail -1 || true)
  # New artifacts of this run, counted by kind (crash, timeout, oom, leak).
  kinds=$(ls "$artifacts" | sort | comm -13 "$logs/$t.before" - |
    grep -oE '^(crash|timeout|oom|leak)' | sort | uniq -c | awk '{printf "%s%s %s", (NR>1?", ":""), $1, $2}' || true)
  if [ -n "$kinds" ]; then
    what="$kinds: $artifacts/"
  elif [ "$rc" -ne 0 ]; then
    what="exit $rc: $logs/$t.log"
  else
    what=none
  fi
  [ "$what" = none ] || found_any=1
  rows+=("$(printf '%-12s %12s %8s %6s %8s %14s  %s' "$t" "${runs:-?}" "${rate:-?}" "${took:-?}s" "${rss:-?}MB" "${corp:-?}" "$what")")
  if [ "${FUZZ_MERGE:-0}" = 1 ]; then
    cargo +nightly fuzz run -a "$t" "$kept" "$new" -- -merge=1 >>"$logs/$t.log" 2>&1
  fi
done

echo
printf '%-12s %12s %8s %6s %8s %14s  %s\n' target executions exec/s time peak-rss "corpus n/size" findings
printf '%s\n' "${rows[@]}"
exit "$found_any"
