# Stage clock for scripts/test.sh: each stage's wall time, and a table of them at the end of the
# run (also when a stage fails), so that every CI log shows where the time went.
#   stage NAME          ends the running stage and starts NAME
#   stage_background NAME LOG -- cmd...  runs a stage beside the others; its row says so
#   stage_wait NAME     waits for a background stage; fails the run if it failed
#   stage_report RC     ends the running stage and prints the table (to stdout and
#                       $stage_table_file)
# A test over $slow_test_budget_s seconds, from the ctest logs given to `stage_ctest_log`, is
# listed below the table (name and time) so that slow tests are seen when they appear.
stage_rows=()
stage_name=""
stage_t0=0
stage_table_file=${stage_table_file:-build/stage-times.txt}
slow_test_budget_s=${TRAINMOUSE_TEST_BUDGET_S:-60}
stage_ctest_logs=()
declare -A stage_bg_pid=() stage_bg_t0=() stage_bg_log=()

stage_end() {
  [ -n "$stage_name" ] || return 0
  stage_rows+=("$stage_name|$((SECONDS - stage_t0))|")
  stage_name=""
}

stage() {
  stage_end
  stage_name=$1
  stage_t0=$SECONDS
  echo "== $1 ($(date -u +%H:%M:%S), $SECONDS s into the run)"
}

stage_background() {  # stage_background NAME LOG -- command...
  local name=$1 log=$2
  shift 3
  echo "== $name: started in the background ($SECONDS s into the run; log $log)"
  # Its own wall time, written when it ends (not when it is waited for).
  (
    t0=$(date +%s)
    rc=0
    "$@" || rc=$?
    echo $(($(date +%s) - t0)) >"$log.seconds"
    exit "$rc"
  ) >"$log" 2>&1 &
  stage_bg_pid[$name]=$!
  stage_bg_t0[$name]=$SECONDS
  stage_bg_log[$name]=$log
}

stage_wait() {  # stage_wait NAME: waits for it and records its own wall time
  local name=$1 rc=0
  wait "${stage_bg_pid[$name]}" || rc=$?
  local own
  own=$(cat "${stage_bg_log[$name]}.seconds" 2>/dev/null || echo 0)
  stage_rows+=("$name|$own|background from ${stage_bg_t0[$name]} s, waited for at $SECONDS s")
  unset "stage_bg_pid[$name]"
  if [ "$rc" != 0 ]; then
    cat "${stage_bg_log[$name]}" >&2
    echo "== $name failed (exit $rc)" >&2
    return "$rc"
  fi
}

stage_ctest_log() { stage_ctest_logs+=("$1"); }

# ctest's own lines: "  12/406 Test  #12: Name ....   Passed   61.23 sec"
stage_slow_tests() {
  local f
  for f in "${stage_ctest_logs[@]}"; do
    [ -f "$f" ] || continue
    awk -v budget="$slow_test_budget_s" -v run="$(basename "$f" .log)" '
      / Test +#[0-9]+: / && $NF == "sec" {
        t = $(NF - 1); name = $0
        sub(/^.* Test +#[0-9]+: /, "", name); sub(/ \.+.*$/, "", name); sub(/ +\*+.*$/, "", name)
        if (t + 0 > budget) printf "  %-10s %-62s %7.1f s\n", run, name, t
      }' "$f"
  done
}

stage_report() {
  local rc=$1 row name secs note total=$SECONDS
  stage_end
  for name in "${!stage_bg_pid[@]}"; do
    kill "${stage_bg_pid[$name]}" 2>/dev/null || true
    stage_rows+=("$name|$((SECONDS - stage_bg_t0[$name]))|background, unfinished")
  done
  mkdir -p "$(dirname "$stage_table_file")"
  {
    echo
    echo "== stage times (wall, s; $(nproc) cores; $(date -u +%Y-%m-%dT%H:%M:%SZ))"
    printf '  %-64s %6s  %s\n' "stage" "wall s" ""
    for row in "${stage_rows[@]}"; do
      IFS='|' read -r name secs note <<<"$row"
      printf '  %-64s %6d  %s\n' "$name" "$secs" "$note"
    done
    printf '  %-64s %6d  %s\n' "total" "$total" "$( [ "$rc" = 0 ] && echo passed || echo "FAILED (exit $rc)")"
    local slow
    slow=$(stage_slow_tests)
    if [ -n "$slow" ]; then
      echo "== tests over the ${slow_test_budget_s} s budget (run, test, wall):"
      echo "$slow"
    else
      echo "== no test over the ${slow_test_budget_s} s budget"
    fi
  } | tee "$stage_table_file"
}
