#!/usr/bin/env bash
# The GPU measurements of BENCHMARKS.md, in phases that each fit one 10-minute command on a GPU host.
#   bash scripts/gpu_measure.sh PHASE OUTDIR [extra --set overrides for the solver benchmarks]
# PHASE: env (device, driver, versions), tests (pytest -k cuda), testsp (the same in four processes at once), solver (bench_solver on CUDA: every method, Table I
# stages, N x K sweep), ncu (Nsight Compute on plain launches of ours), loop (realtime loopback 60 s on CUDA),
# record (--record's effect on the realtime loop's deadlines), goals (scripts/bench_goals.py, seeds 0-2, both
# precisions, in parallel; GOALS_M goals each, default 50), fusion (tests/test_fusion.py on CUDA, then ours with
# mppi.kernels.fusion off / on / full interleaved solve by solve, both precisions, and the stage table), goals_rt
# (bench_goals --driver realtime on CUDA, seeds GOALS_SEEDS one after the other, then the same in lockstep), flood
# and goalflood (issue 13's two floods, with the host's spare cores), sweep (lockstep bench_goals on CUDA for every
# line "label --set ..." of SWEEP_FILE x SWEEP_SEEDS, all at once), obstacles (the collision cost's CUDA tests, then
# ours with 0 / 4 / 16 / 64 obstacles, cost.collision.parallel off (inline) and on (the "collision" stage), all
# interleaved solve by solve, both precisions, with each one's stage breakdown), or several separated by commas.
# goalspage (reproduce.py goals on CUDA, both arms; docs/results.md's section); goalsstart / goalswait (the same detached,
# with the same goals under GOALS_SIDE_SET beside it).
# tick (the robot tick against a solver stub, TICK_S s; then the same with the baseline code in .base/ when carried),
# solverab (ours, this code and the baseline's in .base/ alternated twice, both precisions, with Table I),
# schemes (realtime loopback on CUDA with robot.scheme wait / pipelined / latest, SCHEME_S s each), rt10start (the
# 10-minute realtime run with a new random reachable goal every 5 s, detached so that it outlives the call;
# RT10_PIN=1 pins it as pinab does) and
# rt10wait (the next call: waits for it, copies its results), wire (scripts/bench_wire.py: codec and server overhead),
# franka10start / franka10wait (FRANKA_S s realtime through pylibfranka and franky-sim, .whl/franka.tar.xz carried).
# pagestart / pagewait (docs/results.md and docs/scenarios.md regenerated on CUDA, detached; .whl/mpl.tar.xz carried).
# unixab (the solver link over tcp:// and unix://, realtime loopback and the tick, alternated; RT10_UNIX=1 runs rt10 over unix://).
# fleetbench (bench_solver --batched M = 1..32), fleetloop (the fleet loopback for FLEET_M robots, FLEET_S s realtime on CUDA).
# arms4start / arms4wait (issue 27 item 4: simppi-arm, random goals M = ARMS_M seeds 0-2 and the obstacle scene on the
# Z1 and the xArm 7 of docs/arm_files, on CUDA, detached).
# pinab (the realtime loop plain and with the robot pinned to a core, PIN_FIFO=1 under SCHED_FIFO, alternated).
# SKIP_TESTS=1 leaves out the tests that fusion and obstacles run first (after a testsp phase).
set -uo pipefail
phases=${1:?phase}; out=${2:?outdir}; shift 2
mkdir -p "$out"
py=${PYTHON:-python3}
for phase in ${phases//,/ }; do
  echo "=== $phase ($(date -u +%H:%M:%S))"
  case $phase in
    env)
      { nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv; nproc; uname -r; $py --version
        $py -c 'import warp, mujoco, pinocchio, numpy, zmq; warp.init(); print("warp", warp.config.version, "mujoco",
mujoco.__version__, "pin", pinocchio.__version__, "numpy", numpy.__version__, "pyzmq", zmq.__version__)'
      } 2>&1 | tee "$out/env.txt" ;;
    tests)
      timeout 240 $py -m pytest -q -k cuda -p no:cacheprovider tests 2>&1 | tee "$out/tests_cuda.txt" | tail -40 ;;
    testsp)  # the CUDA tests in four processes at once (correctness only: they share the GPU and the host's cores)
      groups=("tests/test_fusion.py"
              "tests/test_kernels.py tests/test_paper_values.py tests/test_robot_model.py tests/test_self_collision_and_manipulability.py"
              "tests/test_collision_cost.py tests/test_goal_ik.py tests/test_planar_arm.py tests/test_ur5.py"
              "tests/test_methods_and_graph.py tests/test_moving_goal.py tests/test_fleet.py tests/test_stop_bound.py tests/test_staging.py tests/test_self_distance.py tests/test_server.py")
      pids=(); i=0
      for g in "${groups[@]}"; do
        # shellcheck disable=SC2086
        timeout ${TESTS_TIMEOUT:-300} $py -m pytest -q -rfE -k cuda -p no:cacheprovider $g > "$out/tests_g$i.txt" 2>&1 &
        pids+=($!); i=$((i + 1))
      done
      for p in "${pids[@]}"; do wait $p; done
      for f in "$out"/tests_g*.txt; do echo "--- $f"; grep -E "^(FAILED|ERROR)|passed|failed|error" "$f" | tail -25; done ;;
    solver)
      timeout 330 $py scripts/bench_solver.py --device cuda --precision float32 float64 --solves 2000 --warmup 200 \
        --stage-solves 200 --sweep-solves 200 --json "$out/bench_cuda.json" "$@" 2>&1 | tee "$out/bench_cuda.txt" ;;
    solverab)  # ours, this code against the baseline's (.base, carried), alternated over two rounds: p50 / p99 /
      # max and Table I's stages of each, both precisions (issue 28 item 3: the copy in)
      for r in 1 2; do
        for code in new base; do
          [ $code = base ] && [ ! -d .base ] && continue
          script=scripts/bench_solver.py; [ $code = base ] && script=.base/scripts/bench_solver.py
          # the baseline's packages first: its scripts and their child processes import .base's code
          pp=$PYTHONPATH; [ $code = base ] && pp=$PWD/.base:$PYTHONPATH
          PYTHONPATH=$pp timeout 150 $py $script --device cuda --methods ours --precision float32 float64 --solves 2000 \
            --warmup 200 --stage-solves 200 --no-sweep --json "$out/solverab_${code}_$r.json" "$@" 2>&1 \
            | tee "$out/solverab_${code}_$r.txt" | grep -E "^ours|^ours +float|copies|copy in" | sed "s/^/$code $r: /"
        done
      done ;;
    fusion)
      [ -n "${SKIP_TESTS:-}" ] || timeout 240 $py -m pytest -q -k cuda -p no:cacheprovider tests/test_fusion.py 2>&1 \
        | tee "$out/tests_fusion.txt" | tail -5
      timeout 300 $py scripts/bench_solver.py --device cuda --methods ours --precision float32 float64 --solves 2000 \
        --warmup 200 --stage-solves 200 --no-sweep --fusion-ab off on full --json "$out/bench_fusion.json" "$@" 2>&1 \
        | tee "$out/bench_fusion.txt" ;;
    obstacles)  # issue 15 part 6: the collision cost on CUDA, then its cost at 0 / 4 / 16 / 64 obstacles, both paths
      [ -n "${SKIP_TESTS:-}" ] || timeout 300 $py -m pytest -q -k cuda -p no:cacheprovider tests/test_collision_cost.py \
        2>&1 | tee "$out/tests_collision.txt" | tail -5
      timeout 420 $py scripts/bench_solver.py --device cuda --methods ours --precision float32 float64 --solves 2000 \
        --warmup 200 --stage-solves 200 --no-sweep --obstacles 0 4 16 64 --collision-ab off on \
        --json "$out/bench_obstacles.json" "$@" 2>&1 | tee "$out/bench_obstacles.txt" ;;
    ncu)
      timeout 200 ncu --target-processes all -k 'regex:rollout|reduce|update|sample|horizon|preact' --launch-skip 60 \
        --launch-count 12 $py scripts/bench_solver.py --device cuda --methods ours --solves 20 --warmup 10 \
        --stage-solves 5 --no-sweep --set 'mppi.kernels.graph="off"' "$@" > "$out/ncu.txt" 2>&1
      grep -E '^\s+[a-z_]+_kernel|Duration|Registers Per|Achieved Occupancy|Block Size|Grid Size|Theoretical Occ' \
        "$out/ncu.txt" | head -120 ;;
    loop)
      timeout 120 $py scripts/loopback_sim.py --mode realtime --duration 60 --device cuda --json "$out/rt60.json" \
        2>&1 | tee "$out/rt60.txt" | tail -60 ;;
    loopvar)  # the round trip with the link's busy-waits on, and over ipc://, 30 s each (LOOPVAR_S)
      d=${LOOPVAR_S:-30}
      spin=(--set server.poll_spin_us=2000.0 --set robot.wait_spin_us=700.0)
      timeout 90 $py scripts/loopback_sim.py --mode realtime --duration $d --device cuda --json "$out/rt_tcp.json" \
        "$@" 2>&1 | tee "$out/rt_tcp.txt" | grep -E "^robot :|^rtt by hop|^solver:"
      timeout 90 $py scripts/loopback_sim.py --mode realtime --duration $d --device cuda --json "$out/rt_tcp_spin.json" \
        "${spin[@]}" "$@" 2>&1 | tee "$out/rt_tcp_spin.txt" | grep -E "^robot :|^rtt by hop|^solver:"
      timeout 90 $py scripts/loopback_sim.py --mode realtime --duration $d --device cuda --endpoint ipc:///tmp/simppi-rt \
        --json "$out/rt_ipc_spin.json" "${spin[@]}" "$@" 2>&1 | tee "$out/rt_ipc_spin.txt" \
        | grep -E "^robot :|^rtt by hop|^solver:" ;;
    record)
      timeout 200 $py scripts/bench_recording.py --loopback 60 --device cuda --json "$out/record.json" 2>&1 \
        | tee "$out/record.txt" | tail -40 ;;
    goals)  # random reachable 6-D goals, lockstep, solver on CUDA, seeds 0-2 in both precisions, all at once;
      # GOALS_CONFIG=FILE adds --config FILE (e.g. scripts/goal_ik.toml), GOALS_SEEDS / GOALS_PRECISIONS other sets
      pids=(); conf=()
      [ -n "${GOALS_CONFIG:-}" ] && conf=(--config "$GOALS_CONFIG")
      for prec in ${GOALS_PRECISIONS:-float32 float64}; do for seed in ${GOALS_SEEDS:-0 1 2}; do
        timeout ${GOALS_TIMEOUT:-280} $py scripts/bench_goals.py --goals ${GOALS_M:-50} --hold 5 --seed $seed \
          "${conf[@]}" --set 'server.device="cuda:0"' --set "mppi.kernels.precision=\"$prec\"" \
          --json "$out/goals_${prec}_$seed.json" > "$out/goals_${prec}_$seed.txt" 2>&1 & pids+=($!)
      done; done
      for p in "${pids[@]}"; do wait $p; done
      tail -n 12 "$out"/goals_*.txt ;;
    goals_rt)  # random goals in realtime on CUDA (two processes), then the same goals in lockstep on CUDA
      for seed in ${GOALS_SEEDS:-1 2}; do
        timeout ${GOALS_TIMEOUT:-200} $py scripts/bench_goals.py --driver realtime --goals ${GOALS_M:-10} --hold 5 \
          --seed $seed --quiet --set 'server.device="cuda:0"' "$@" --json "$out/goals_rt_$seed.json" \
          > "$out/goals_rt_$seed.txt" 2>&1
        tail -n 14 "$out/goals_rt_$seed.txt"
      done
      pids=()
      for seed in ${GOALS_SEEDS:-1 2}; do
        timeout ${GOALS_TIMEOUT:-200} $py scripts/bench_goals.py --goals ${GOALS_M:-10} --hold 5 --seed $seed --quiet \
          --set 'server.device="cuda:0"' "$@" --json "$out/goals_ls_$seed.json" > "$out/goals_ls_$seed.txt" 2>&1 &
        pids+=($!)
      done
      for p in "${pids[@]}"; do wait $p; done
      tail -n 14 "$out"/goals_ls_*.txt ;;
    flood)  # issue 13: legitimate answers with and without a flood, solver on CUDA and on the CPU, spare cores
      timeout 120 $py scripts/bench_flood.py --device cuda --unbounded --json "$out/flood_cuda.json" 2>&1 \
        | tee "$out/flood_cuda.txt" | tail -25
      timeout 90 $py scripts/bench_flood.py --device cpu --json "$out/flood_cpu.json" 2>&1 \
        | tee "$out/flood_cpu.txt" | tail -15 ;;
    goalflood)  # issue 13: 10k live goals at full rate into a realtime robot, solver on CUDA
      timeout 150 $py scripts/bench_goal_flood.py --device cuda --unbounded --json "$out/goal_flood.json" 2>&1 \
        | tee "$out/goal_flood.txt" | tail -12 ;;
    sweep)  # lockstep random goals on CUDA, many settings x seeds at once: SWEEP_FILE lines "label --set a=b ..."
      pids=()
      while read -r label sets; do
        [ -z "$label" ] || [ "${label:0:1}" = "#" ] && continue
        for seed in ${SWEEP_SEEDS:-0 1 2}; do
          # shellcheck disable=SC2086
          eval timeout ${SWEEP_TIMEOUT:-500} $py scripts/bench_goals.py --goals ${SWEEP_M:-50} --hold 5 --seed $seed \
            --quiet --set "'server.device=\"cuda:0\"'" $sets --json "$out/sweep_${label}_$seed.json" \
            > "$out/sweep_${label}_$seed.txt" 2>&1 &
          pids+=($!)
        done
      done < "${SWEEP_FILE:?SWEEP_FILE}"
      for p in "${pids[@]}"; do wait $p; done
      grep -H "bench_goals:" "$out"/sweep_*.txt ;;
    goalspage)  # docs/results.md's goals section on CUDA: both arms, seeds 0-2, M = 50, six workers at once; needs
      # matplotlib (.whl/mpl.tar.xz, carried); a quick run first, and bench_goals itself (sweep) if that fails
      mkdir -p /tmp/mpl && tar -xJf .whl/mpl.tar.xz -C /tmp/mpl && export PYTHONPATH=$PYTHONPATH:/tmp/mpl
      if timeout 120 $py scripts/reproduce.py --quick --no-progress goals --device cuda --out "$out/quick" \
          > "$out/quick.txt" 2>&1; then
        timeout ${GOALS_TIMEOUT:-430} $py scripts/reproduce.py --no-progress goals --device cuda --jobs 6 \
          --out "$out/page" 2>&1 | tee "$out/page.txt" | tail -20
        grep -A12 "^## Random" "$out/page/results.md" 2>/dev/null | head -30
      else
        tail -20 "$out/quick.txt"
        echo "fr3" > /tmp/arms.txt; echo "ur5 --set 'model.robot=\"ur5\"'" >> /tmp/arms.txt
        SWEEP_FILE=/tmp/arms.txt SWEEP_M=50 SWEEP_TIMEOUT=${GOALS_TIMEOUT:-400} bash "$0" sweep "$out"
      fi ;;
    goalsstart)  # docs/results.md's goals section on CUDA (reproduce.py goals, both arms, seeds 0-2, six workers),
      # and beside it the same goals with GOALS_SIDE_SET (default: the solver's self-distance term on; it is off by
      # default) through bench_goals,
      # detached so that they outlive the call; matplotlib from .whl/mpl.tar.xz (carried), kept in $HOME/mpl
      [ -f .whl/mpl.tar.xz ] && mkdir -p "$HOME/mpl" && tar -xJf .whl/mpl.tar.xz -C "$HOME/mpl"
      rm -rf "$HOME/goals" && mkdir -p "$HOME/goals"
      # GOALS_PAGE=0: the side runs alone (beside pagestart, whose reproduce.py runs the goals section itself)
      if [ "${GOALS_PAGE:-1}" != 0 ]; then
        PYTHONPATH=${PYTHONPATH:-}:$HOME/mpl setsid nohup bash -c '
          d=$HOME/goals
          '"$py"' scripts/reproduce.py --no-progress goals --device cuda --jobs 6 --out $d/page > $d/page.txt 2>&1
          echo $? > $d/page.rc' > /dev/null 2>&1 < /dev/null &
      else echo skipped > "$HOME/goals/page.rc"; fi
      for arm in fr3 ur5; do
        for seed in 0 1 2; do
          setsid nohup $py scripts/bench_goals.py --goals ${GOALS_M:-50} --hold 5 --seed $seed --quiet \
            --set "model.robot=\"$arm\"" --set 'server.device="cuda:0"' --set "${GOALS_SIDE_SET:-cost.self_distance.enabled=true}" \
            --json "$HOME/goals/side_${arm}_$seed.json" > "$HOME/goals/side_${arm}_$seed.txt" 2>&1 < /dev/null &
        done
      done
      echo "goals started" ;;
    goalswait)  # the next call after goalsstart: wait for all (up to GOALS_WAIT s), then the page, its data and the runs
      for _ in $(seq "${GOALS_WAIT:-580}"); do
        n=$(ls "$HOME"/goals/side_*.json 2>/dev/null | wc -l)
        [ -s "$HOME/goals/page.rc" ] && [ "$n" -ge 6 ] && break; sleep 1; done
      echo "page rc $(cat "$HOME/goals/page.rc" 2>/dev/null), side runs done: $(ls "$HOME"/goals/side_*.json 2>/dev/null | wc -l)"
      tail -25 "$HOME/goals/page.txt"; grep -h "bench_goals:" "$HOME"/goals/side_*.txt
      mkdir -p "$out" && cp -r "$HOME/goals/." "$out/" 2>/dev/null ;;
    arms4start)  # issue 27 item 4: the two arms simppi does not ship (docs/arms.md), detached (setsid): simppi-arm for
      # each (both at once, into $HOME/arms/NAME; a folder already there has its current steps skipped, seconds),
      # then random reachable goals on
      # both, seeds 0-2 (ARMS_M goals each, 5 s holds, lockstep, solver on CUDA, all six at once), then each arm's
      # obstacle scene (docs/arm_files/scenes) with the collision cost on and off; ARMS_SET: one more --set for the
      # goals (e.g. ARMS_SET=cost.self_distance.enabled=false: docs/arms.md, the xArm 7's goal 4)
      mkdir -p "$HOME/arms4" && rm -f "$HOME/arms4"/*
      py="$py" ARMS_M="${ARMS_M:-50}" ARMS_SET="${ARMS_SET:-}" setsid nohup bash -c '
        d=$HOME/arms4; pids=()
        for a in z1 xarm7; do
          { t0=$SECONDS; $py scripts/simppi_arm.py docs/arm_files/$a.toml --out "$HOME/arms/$a" --workers 4
            echo "simppi-arm $a: exit $?, $((SECONDS - t0)) s wall"; } > $d/arm_$a.txt 2>&1 & pids+=($!)
        done
        for p in "${pids[@]}"; do wait $p; done
        pids=()
        for a in z1 xarm7; do for s in 0 1 2; do
          timeout 3000 $py scripts/bench_goals.py --arm "$HOME/arms/$a/arm.toml" --goals $ARMS_M --hold 5 --seed $s \
            --quiet --set "server.device=\"cuda:0\"" ${ARMS_SET:+--set "$ARMS_SET"} --json $d/goals_${a}_$s.json \
            > $d/goals_${a}_$s.txt 2>&1 &
          pids+=($!)
        done; done
        for p in "${pids[@]}"; do wait $p; done
        for a in z1 xarm7; do
          $py -m harness.scenarios docs/arm_files/scenes/${a}_obstacle_box.toml --arm "$HOME/arms/$a/arm.toml" \
            --device cuda --json $d/scene_$a.json > $d/scene_$a.txt 2>&1
          $py -m harness.scenarios docs/arm_files/scenes/${a}_obstacle_box.toml --arm "$HOME/arms/$a/arm.toml" \
            --device cuda --set cost.collision.enabled=false --json $d/scene_${a}_off.json > $d/scene_${a}_off.txt 2>&1
        done
        touch $d/done' > "$HOME/arms4/driver.txt" 2>&1 < /dev/null &
      echo "arms4 started (pid $!)" ;;
    arms4wait)  # the next call after arms4start (again until it says done): wait (up to ARMS4_WAIT s), then results
      for _ in $(seq "${ARMS4_WAIT:-590}"); do [ -e "$HOME/arms4/done" ] && break; sleep 1; done
      cp "$HOME"/arms4/* "$out/" 2>/dev/null
      for a in z1 xarm7; do cp "$HOME/arms/$a/report.txt" "$out/report_$a.txt" 2>/dev/null; done
      [ -e "$HOME/arms4/done" ] && echo "arms4 done" || echo "arms4 still running"
      grep -h "s wall$" "$out"/arm_*.txt 2>/dev/null; grep -H "bench_goals:" "$out"/goals_*.txt
      grep -H "^RESULT" "$out"/scene_*.txt ;;
    tick)  # the robot's own work: the product's loop against harness.stub_solver, this code then the baseline's
      d=${TICK_S:-60}
      timeout $((d + 90)) $py scripts/bench_tick.py --duration "$d" --json "$out/tick.json" 2>&1 | tee "$out/tick.txt" \
        | tail -12
      if [ -d .base ]; then
        PYTHONPATH=$PWD/.base:$PYTHONPATH timeout $((d + 90)) $py .base/scripts/bench_tick.py --duration "$d" --json "$out/tick_base.json" 2>&1 \
          | tee "$out/tick_base.txt" | tail -12
      fi ;;
    schemes)  # the command schemes on CUDA, one after the other, the same goal (Fig. 11)
      for sc in wait pipelined latest; do
        timeout 150 $py scripts/loopback_sim.py --mode realtime --duration "${SCHEME_S:-30}" --device cuda \
          --set "robot.scheme=\"$sc\"" --json "$out/scheme_$sc.json" "$@" 2>&1 | tee "$out/scheme_$sc.txt" \
          | grep -E "^robot :|^ticks :|^rtt by hop|^0 |answers at"
      done ;;
    unixab)  # one host: the solver link over tcp:// and over unix:// (Unix sockets, shared.unix_link), the realtime
      # loopback on CUDA (UNIXAB_S s each, Fig. 11's goal) in the order of UNIXAB_RUNS (tcp, unix, unix_spin: with
      # server.poll_spin_us = 1000 and robot.wait_spin_us = 300, unix_spin_wait: that with robot.scheme = "wait"),
      # then the tick against the stub over both
      for run in ${UNIXAB_RUNS:-tcp unix unix_spin unix_spin_wait tcp unix_spin}; do
        ep="tcp://127.0.0.1:*"; sets=()
        case $run in unix*) ep="unix:///tmp/simppi-ab.sock" ;; esac
        case $run in *spin*) sets+=(--set server.poll_spin_us=1000.0 --set robot.wait_spin_us=300.0) ;; esac
        case $run in *wait) sets+=(--set 'robot.scheme="wait"') ;; esac
        n=1; while [ -e "$out/ab_${run}_$n.json" ]; do n=$((n + 1)); done
        timeout 150 $py scripts/loopback_sim.py --mode realtime --duration "${UNIXAB_S:-30}" --device cuda \
          --endpoint "$ep" --verbose --json "$out/ab_${run}_$n.json" "${sets[@]}" "$@" 2>&1 \
          | tee "$out/ab_${run}_$n.txt" | grep -E "^robot :|^ticks :|^rtt by hop|^solver:|answers at"
      done
      for tr in ${UNIXAB_TICK:-tcp unix}; do
        ep="tcp://127.0.0.1:*"; [ $tr = unix ] && ep="unix:///tmp/simppi-tick.sock"
        timeout 120 $py scripts/bench_tick.py --duration "${TICK_S:-30}" --endpoint "$ep" \
          --json "$out/tick_$tr.json" 2>&1 | tee "$out/tick_$tr.txt" | tail -11
      done ;;
    fleetbench)  # one solver, many arms: the batched solve of M = 1..32 robots next to M single solves (bench_solver
      # --batched), both precisions
      timeout 300 $py scripts/bench_solver.py --device cuda --methods ours --precision float32 float64 --no-sweep \
        --solves ${FLEET_SOLVES:-1000} --warmup 100 --stage-solves 50 --batched 1 2 4 8 16 32 \
        --json "$out/batched.json" "$@" 2>&1 | tee "$out/batched.txt" | grep -E "M +[0-9]+:|^==|Error|error" ;;
    fleetloop)  # the fleet loopback: loopback_sim --robots M, realtime on CUDA, FLEET_S s, for each M of FLEET_M
      for m in ${FLEET_M:-16 32}; do
        # FLEET_ENDPOINT (e.g. unix:///tmp/simppi-fleet.sock): the solver link's endpoint (default tcp, any port)
        timeout $(( ${FLEET_S:-60} + 200 )) $py scripts/loopback_sim.py --robots "$m" --mode realtime \
          --duration "${FLEET_S:-60}" --device cuda --endpoint "${FLEET_ENDPOINT:-tcp://127.0.0.1:*}" \
          --json "$out/fleet_$m.json" 2>&1 | tee "$out/fleet_$m.txt" | tail -30
      done ;;
    pagestart)  # docs/results.md (every experiment of scripts/reproduce.py) and docs/scenarios.md (scripts/scenarios_report.py)
      # regenerated on CUDA, both at once, detached so that they outlive the call; into a copy of docs/ under
      # $HOME/page (the next call's tree is a fresh copy); matplotlib from .whl/mpl.tar.xz (carried), kept in $HOME/mpl
      [ -f .whl/mpl.tar.xz ] && mkdir -p "$HOME/mpl" && tar -xJf .whl/mpl.tar.xz -C "$HOME/mpl"
      rm -rf "$HOME/page" && mkdir -p "$HOME/page" && cp -r docs "$HOME/page/docs"
      PYTHONPATH=${PYTHONPATH:-}:$HOME/mpl setsid nohup bash -c '
        d=$HOME/page
        '"$py"' scripts/reproduce.py --no-progress --device cuda --jobs '"${PAGE_JOBS:-8}"' --out $d/docs \
          > $d/reproduce.txt 2>&1; echo $? > $d/reproduce.rc' > /dev/null 2>&1 < /dev/null &
      PYTHONPATH=${PYTHONPATH:-}:$HOME/mpl setsid nohup bash -c '
        d=$HOME/page
        '"$py"' scripts/scenarios_report.py --device cuda --jobs ${SCEN_JOBS:-6} --save $d/scen-runs --out $d/docs > $d/scenarios.txt 2>&1; echo $? > $d/scenarios.rc
        ' > /dev/null 2>&1 < /dev/null &
      echo "page started" ;;
    pagewait)  # the next call after pagestart: wait for both (up to PAGE_WAIT s), then the pages and their data
      for _ in $(seq "${PAGE_WAIT:-580}"); do
        [ -s "$HOME/page/reproduce.rc" ] && [ -s "$HOME/page/scenarios.rc" ] && break; sleep 1; done
      echo "reproduce rc $(cat "$HOME/page/reproduce.rc" 2>/dev/null), scenarios rc $(cat "$HOME/page/scenarios.rc" 2>/dev/null)"
      tail -12 "$HOME/page/reproduce.txt"; tail -5 "$HOME/page/scenarios.txt"
      mkdir -p "$out/docs" && cp -r "$HOME/page/docs/results.md" "$HOME/page/docs/scenarios.md" \
        "$HOME/page/docs/results_data" "$HOME/page/docs/img" "$out/docs/" 2>/dev/null
      cp "$HOME/page/"*.txt "$out/" 2>/dev/null; cp -r "$HOME/page/scen-runs" "$out/" 2>/dev/null ;;
    pinab)  # issue 23: the realtime loop on CUDA as it is, and with the robot on a core of its own (PIN_FIFO=1: under
      # SCHED_FIFO) with its memory locked (robot.cpu_affinity / realtime_priority / lock_memory; the solver and the driver on
      # the other cores through taskset), PIN_S s of random goals each (5 s each), alternated twice
      n=$(nproc); g=$(( ${PIN_S:-60} / 5 ))
      for round in 1 2; do
        for mode in plain pinned; do
          if [ $mode = pinned ]; then
            pre=(taskset -c "3-$((n - 1))"); sets=(--set 'robot.cpu_affinity=[2]' --set 'robot.lock_memory=true')
            # SCHED_FIFO only with PIN_FIFO=1: the lease hosts refuse it (Operation not permitted, sixth lease)
            [ "${PIN_FIFO:-0}" = 1 ] && sets+=(--set 'robot.realtime_priority=80')
          else pre=(); sets=(); fi
          timeout 200 "${pre[@]}" $py scripts/bench_goals.py --driver realtime --goals "$g" --hold 5 --seed 1 --quiet \
            --set 'server.device="cuda:0"' "${sets[@]}" "$@" --json "$out/pin_${mode}_$round.json" 2>&1 \
            | tee "$out/pin_${mode}_$round.txt" | grep -E "reached|realtime|tick|overrun|brake" | head -12
        done
      done ;;
    rt10start)  # 10 minutes realtime, a new random reachable goal every 5 s, solver on CUDA; detached (setsid)
      mkdir -p "$HOME/rt10" && rm -f "$HOME/rt10"/*
      # RT10_PIN=1: the robot on core 2 with its memory locked (PIN_FIFO=1: also SCHED_FIFO 80), the rest on cores 3+
      pre=(); sets=()
      if [ "${RT10_PIN:-0}" = 1 ]; then
        pre=(taskset -c "3-$(( $(nproc) - 1 ))"); sets=(--set 'robot.cpu_affinity=[2]' --set 'robot.lock_memory=true')
        [ "${PIN_FIFO:-0}" = 1 ] && sets+=(--set 'robot.realtime_priority=80')
      fi
      # RT10_UNIX=1: the solver link over unix:// (shared.unix_link) instead of tcp://
      [ "${RT10_UNIX:-0}" = 1 ] && sets+=(--set 'server.endpoint="unix:///tmp/simppi-rt10.sock"')
      setsid nohup "${pre[@]}" $py scripts/bench_goals.py --driver realtime --goals "${RT10_GOALS:-120}" --hold 5 \
        --seed "${RT10_SEED:-1}" --quiet --set 'server.device="cuda:0"' "${sets[@]}" "$@" --json "$HOME/rt10/rt10.json" \
        > "$HOME/rt10/rt10.txt" 2>&1 < /dev/null &
      echo "rt10 started (pid $!)" ;;
    rt10wait)  # the next call after rt10start: wait for it (up to RT10_WAIT s), then its results
      for _ in $(seq "${RT10_WAIT:-590}"); do [ -s "$HOME/rt10/rt10.json" ] && break; sleep 1; done
      cp "$HOME"/rt10/* "$out/" 2>/dev/null; tail -20 "$out/rt10.txt" ;;
    wire)  # issue 23 part 3: the codec per message and the server's in-solver time minus its solve (no GPU needed)
      timeout 200 $py scripts/bench_wire.py --repeat 20000 --states 5000 --json "$out/wire.json" 2>&1 \
        | tee "$out/wire.txt" | tail -14 ;;
    franka10start)  # issue 23 part 5: FRANKA_S s (600) realtime through pylibfranka and franky-sim, solver on CUDA;
      # needs franky-sim and pylibfranka on the path (FRANKA_SITE, default $HOME/franka-site: .whl/franka.tar.xz
      # unpacked there when carried); sim, solver and robot on cores of their own; detached (setsid)
      fs=${FRANKA_SITE:-$HOME/franka-site}  # FRANKA_SITE given: used as it is (e.g. a venv's site-packages)
      [ -z "${FRANKA_SITE:-}" ] && [ -f .whl/franka.tar.xz ] && mkdir -p "$fs" && tar -xJf .whl/franka.tar.xz -C "$fs"
      mkdir -p "$HOME/fr10" && rm -f "$HOME/fr10"/*
      PYTHONPATH=$PYTHONPATH:$fs setsid nohup bash -c '
        d=$HOME/fr10; ep=tcp://127.0.0.1:5601
        taskset -c 0-3 '"$py"' -m franky_sim.run_server --simulator mujoco --hostname 127.0.0.1 > $d/sim.txt 2>&1 &
        sim=$!
        taskset -c 4-7 '"$py"' -m solver_side.cli --device '"${FRANKA_DEVICE:-cuda}"' --endpoint $ep > $d/solver.txt 2>&1 & sv=$!
        for _ in $(seq 120); do grep -q "as the robot IP address" $d/sim.txt && grep -q "ready on" $d/solver.txt \
          && break; sleep 1; done
        taskset -c 8-11 '"$py"' -m robot_side.cli --endpoint $ep --mode realtime --plant franka --robot-ip 127.0.0.1 \
          --duration '"${FRANKA_S:-600}"' --set "franka.realtime=\"ignore\"" --json $d/franka.json.tmp \
          > $d/robot.txt 2>&1
        echo $? > $d/rc; kill $sv; sleep 2; kill $sim; mv $d/franka.json.tmp $d/franka.json 2>/dev/null \
          || echo "{}" > $d/franka.json' > "$HOME/fr10/driver.txt" 2>&1 < /dev/null &
      echo "franka10 started (pid $!)" ;;
    franka10wait)  # the next call after franka10start: wait for it (up to FRANKA_WAIT s), then its results
      for _ in $(seq "${FRANKA_WAIT:-590}"); do [ -s "$HOME/fr10/franka.json" ] && break; sleep 1; done
      cp "$HOME"/fr10/* "$out/" 2>/dev/null; echo "rc $(cat "$out/rc" 2>/dev/null)"; tail -30 "$out/robot.txt"
      $py - "$out/franka.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
r, p = s.get("robot", {}), s.get("plant") or {}
print({k: r.get(k) for k in ("ticks", "deadline_misses", "tick_overruns", "brake_events", "scheme", "command_age_ticks")})
print({k: p.get(k) for k in ("sent", "reads", "min_success_rate", "robot_ticks_missed", "late_reads",
                            "max_consecutive_lost", "contract_held", "finish")})
print("torque", r.get("tick_phases_us", {}).get("torque"), "rtt", r.get("rtt_us"))
PY
      ;;
    *) echo "unknown phase $phase" >&2; exit 2 ;;
  esac
done
