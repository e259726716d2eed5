#!/usr/bin/env bash
# The Slurm example run for real (CI runs it last): a single-node Slurm 22.05 on loopback
# (Debian's slurm-wlm and munge, installed with apt-get when missing; munged, slurmctld and
# slurmd with their configuration, state, spool and logs in a temporary folder, ports
# bound on 127.0.0.1 only), then deploy/slurm/batch.sbatch submitted as the README says,
#   bash deploy/slurm/batch.sbatch regression.csv results baseline
# from a folder with a manifest of 7 recordings (the bundled fixtures paper, distortion,
# bad-input, ros2-bag, ros2-bag-tf and two recordings rendered by `simulate --render
# --record`, a folder and an .mcap): the array of 4 shards, then the report job. Waits (at
# most SLURM_CHECK_TIMEOUT s, 900 unless set) for the report and checks it: 7 recordings,
# 0 failed, 0 regressed against a baseline of 2 of them run here with `batch`, and the
# report job ended with exit code 0. Prints how long each part took. Everything it started
# (jobs, daemons, the folder) is stopped or removed on exit, also on failure.
#
#   tools/slurm-check.sh      # as root (slurmd launches the jobs; apt-get installs)
#
# The binary: STEREOSERVO_BIN, else the debug binary of the test command (`cargo test
# --all-features --no-run`, nothing to build after `cargo test --all-features`).
# SLURM_CHECK_KEEP=DIR keeps a copy of the folder (configuration, logs, recordings, results).
# Exit: 0 the report is as expected; 1 it is not (or it did not come in time); 2 the
# set-up failed (not root, no binary, a daemon did not start).
set -euo pipefail
cd "$(dirname "$0")/.."
repo="$PWD"
t_start=$SECONDS
timeout_s="${SLURM_CHECK_TIMEOUT:-900}"
say() { echo "slurm-check: $*"; }
die() { echo "slurm-check: $2" >&2; exit "$1"; }

[ "$(id -u)" = 0 ] || die 2 "needs root (slurmd runs the jobs, apt-get installs slurm-wlm and munge)"

# The binary, on PATH for the jobs: the script runs `stereoservo`, and sbatch passes the
# submitting shell's environment on to the jobs (--export=ALL, its default).
if [ -n "${STEREOSERVO_BIN:-}" ]; then
    bin="$STEREOSERVO_BIN"
else
    cargo test --quiet --all-features --no-run
    bin="${CARGO_TARGET_DIR:-target}/debug/stereoservo"
fi
[ -x "$bin" ] || die 2 "no binary at $bin (cargo test --all-features --no-run, or set STEREOSERVO_BIN)"
bin="$(realpath "$bin")"

# Slurm and munge, from the distribution.
sbin=/usr/sbin
if ! [ -x "$sbin/slurmctld" ] || ! [ -x "$sbin/slurmd" ] || ! [ -x "$sbin/munged" ] \
    || ! command -v sbatch >/dev/null; then
    say "installing slurm-wlm and munge (apt-get)"
    export DEBIAN_FRONTEND=noninteractive
    install=(apt-get install -y -q --no-install-recommends slurm-wlm munge)
    if ! apt_out="$("${install[@]}" 2>&1)"; then # the package lists may be missing or stale
        apt_out="$(apt-get update -q 2>&1 && "${install[@]}" 2>&1)" \
            || { echo "$apt_out" >&2; die 2 "apt-get could not install slurm-wlm and munge"; }
    fi
fi
slurm_version="$("$sbin/slurmctld" -V)"
t_installed=$SECONDS

work="$(mktemp -d /tmp/slurm-check.XXXXXX)"
chmod 755 "$work"
munged_pid=""; slurmctld_pid=""; slurmd_pid=""; jobs_submitted=()
stop_pid() { # PID NAME: TERM, up to 10 s to go, then KILL
    local pid="$1"
    kill -0 "$pid" 2>/dev/null || return 0
    kill -TERM "$pid" 2>/dev/null || true
    for _ in $(seq 1 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
    if kill -0 "$pid" 2>/dev/null; then say "$2 (pid $pid) did not stop: killed"; kill -KILL "$pid" 2>/dev/null || true; fi
    wait "$pid" 2>/dev/null || true
}
leftovers() { # the pids with their cwd or an open file in $work, this shell's aside
    find /proc/[0-9]*/cwd /proc/[0-9]*/fd/ -maxdepth 1 \( -lname "$work" -o -lname "$work/*" \) \
        2>/dev/null | cut -d/ -f3 | sort -un | grep -vxE "$$|$BASHPID" || true
}
cleanup() {
    local rc=$? f
    trap - EXIT
    if [ "${#jobs_submitted[@]}" -gt 0 ] && [ -n "$slurmctld_pid" ] && kill -0 "$slurmctld_pid" 2>/dev/null; then
        # The jobs first, so that no slurmstepd or stereoservo outlives the node.
        scancel --quiet "${jobs_submitted[@]}" 2>/dev/null || true
        for _ in $(seq 1 60); do
            squeue --noheader --states=all --jobs="$(IFS=,; echo "${jobs_submitted[*]}")" --format=%T 2>/dev/null \
                | grep -qvE 'COMPLETED|CANCELLED|FAILED|TIMEOUT|OUT_OF_MEMORY|NODE_FAIL|PREEMPTED|BOOT_FAIL|DEADLINE' || break
            sleep 0.5
        done
    fi
    [ -z "$slurmd_pid" ] || stop_pid "$slurmd_pid" slurmd
    [ -z "$slurmctld_pid" ] || stop_pid "$slurmctld_pid" slurmctld
    [ -z "$munged_pid" ] || stop_pid "$munged_pid" munged
    # Should a job have outlived its node (slurmstepd runs on by itself): whatever still
    # has a file or its working folder in this check's folder is one of its processes.
    local left
    left="$(leftovers)"
    if [ -n "$left" ]; then
        say "stopping what the jobs left running: pids ${left//$'\n'/ }"
        # shellcheck disable=SC2086
        kill -TERM $left 2>/dev/null || true; sleep 2
        # shellcheck disable=SC2086
        kill -KILL $left 2>/dev/null || true
    fi
    if [ "$rc" != 0 ] && [ -d "$work" ]; then
        for f in "$work"/site/*.out "$work"/log/*.log; do
            [ -f "$f" ] && { echo "--- ${f#"$work"/} (last lines)"; tail -n 15 "$f"; }
        done >&2
    fi
    if [ -n "${SLURM_CHECK_KEEP:-}" ] && [ -d "$work" ]; then
        rm -rf "$SLURM_CHECK_KEEP" && cp -r "$work" "$SLURM_CHECK_KEEP" && say "kept in $SLURM_CHECK_KEEP"
    fi
    rm -rf "$work"
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# Two free TCP ports on 127.0.0.1 (a Slurm already on the machine keeps 6817/6818).
read -r ctld_port slurmd_port < <(python3 -c '
import socket
s = [socket.socket() for _ in range(2)]
for x in s: x.bind(("127.0.0.1", 0))
print(*(x.getsockname()[1] for x in s))')

# munged: a fresh key, its socket in the folder (the key's folder only root can read).
mkdir -p "$work/munge-key" "$work/munge" "$work/state" "$work/spool" "$work/log"
chmod 700 "$work/munge-key" "$work/state" "$work/spool"
head -c 1024 /dev/urandom > "$work/munge-key/munge.key"
chmod 400 "$work/munge-key/munge.key"
socket="$work/munge/munge.socket"
setsid "$sbin/munged" --foreground --force --key-file="$work/munge-key/munge.key" --socket="$socket" \
    --pid-file="$work/munge/munged.pid" --seed-file="$work/munge/munged.seed" \
    >"$work/log/munged.log" 2>&1 &
munged_pid=$!

cpus="$(nproc)"
mem_mb="$(awk '/^MemTotal:/ { print int($2 / 1024) }' /proc/meminfo)"
export SLURM_CONF="$work/slurm.conf"
# The node as the issue describes it. NoCtldInAddrAny/NoInAddrAny: slurmctld and slurmd
# listen on their addresses (127.0.0.1), not on every interface. config_overrides: the node
# is taken as configured (at least the 2 CPUs and 2 GB of the example's tasks), not drained
# when the hardware differs.
cat > "$SLURM_CONF" <<EOF
ClusterName=stereoservo-check
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
CommunicationParameters=NoCtldInAddrAny,NoInAddrAny
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$socket
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SwitchType=switch/none
MpiDefault=none
MailProg=/bin/true
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SlurmdParameters=config_overrides
ReturnToService=2
MinJobAge=3600
NodeName=localhost NodeAddr=127.0.0.1 CPUs=$(( cpus > 2 ? cpus : 2 )) RealMemory=$(( mem_mb > 2048 ? mem_mb : 2048 )) State=UNKNOWN
PartitionName=check Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF
for _ in $(seq 1 50); do [ -S "$socket" ] && break; sleep 0.2; done
[ -S "$socket" ] || die 2 "munged did not start (see its log)"
setsid "$sbin/slurmctld" -D -c >/dev/null 2>&1 &
slurmctld_pid=$!
setsid "$sbin/slurmd" -D -N localhost >/dev/null 2>&1 &
slurmd_pid=$!
state=""
for _ in $(seq 1 120); do
    kill -0 "$slurmctld_pid" 2>/dev/null || die 2 "slurmctld exited (see its log)"
    kill -0 "$slurmd_pid" 2>/dev/null || die 2 "slurmd exited (see its log)"
    state="$(sinfo --noheader --nodes=localhost --format=%T 2>/dev/null || true)"
    [ "$state" = idle ] && break
    sleep 0.5
done
[ "$state" = idle ] || die 2 "node localhost not idle after 60 s (state: ${state:-none})"
# Every TCP or UDP socket the daemons listen on (munged has only its Unix socket).
if command -v ss >/dev/null; then
    listening="$(ss -Htulnp | grep -E "pid=($munged_pid|$slurmctld_pid|$slurmd_pid)," | awk '{ print $5 }' | sort | tr '\n' ' ')"
    say "$slurm_version, one node, listening on ${listening% }"
    for a in $listening; do
        case "$a" in 127.0.0.1:*) ;; *) die 2 "a daemon listens on $a, not on loopback only";; esac
    done
else
    say "$slurm_version, one node (no ss here to list what it listens on)"
fi
t_node=$SECONDS

# The manifest: 5 bundled fixtures, 2 rendered recordings (a folder and an .mcap), in a
# folder as a user has it on a login node (deploy/ and fixtures/ linked from the checkout).
# The rendered ones are replayed with the goal they were rendered with
# (fixtures/pre-grasp.toml), bad-input with the defaults (an empty config cell); the ROS 2
# bags have no project metadata: their rig and robot frames come from the config column.
site="$work/site"; mkdir -p "$site/recordings"
ln -s "$repo/deploy" "$site/deploy"; ln -s "$repo/fixtures" "$site/fixtures"
"$bin" simulate --render --scenario paper --seed 1 --record "$site/recordings/rendered-paper" >/dev/null
"$bin" simulate --render --scenario second-rig --seed 2 --record "$site/recordings/rendered-second-rig.mcap" >/dev/null
printf '[recording]\nrig_from_robot = [0,-1,0, 0,0,-1, 1,0,0]\n' > "$site/recordings/ros2-bag.toml"
printf '[recording]\ntf_parent = "base_link"\ntf_child = "tool0"\n' > "$site/recordings/ros2-bag-tf.toml"
cat > "$site/regression.csv" <<'EOF'
name,recording,config
paper,fixtures/paper,fixtures/pre-grasp.toml
distortion,fixtures/distortion,fixtures/pre-grasp.toml
bad-input,fixtures/bad-input,
ros2-bag,fixtures/ros2-bag,recordings/ros2-bag.toml
ros2-bag-tf,fixtures/ros2-bag-tf,recordings/ros2-bag-tf.toml
rendered-paper,recordings/rendered-paper,fixtures/pre-grasp.toml
rendered-second-rig,recordings/rendered-second-rig.mcap,fixtures/pre-grasp.toml
EOF
# The baseline: 2 of them, run here by `batch` itself.
grep -E '^(name|bad-input|ros2-bag-tf),' "$site/regression.csv" > "$site/baseline.csv"
"$bin" batch "$site/baseline.csv" --out "$site/baseline" --jobs 2 >/dev/null
t_manifest=$SECONDS

# Submitted as the README says, from that folder (the jobs run there: relative paths and
# their .out files), with `stereoservo` on the PATH the jobs get.
mkdir -p "$work/bin"; ln -s "$bin" "$work/bin/stereoservo"
submitted="$(cd "$site" && PATH="$work/bin:$PATH" bash deploy/slurm/batch.sbatch regression.csv results baseline)"
echo "$submitted"
read -r array_id report_id < <(sed -n 's/^submitted array \([0-9]*\) and report \([0-9]*\)$/\1 \2/p' <<<"$submitted")
[ -n "${report_id:-}" ] || die 1 "batch.sbatch did not say which jobs it submitted"
jobs_submitted=("$array_id" "$report_id")
tasks="$(squeue --noheader --array --jobs="$array_id" --format=%i | wc -l)"
[ "$tasks" = 4 ] || die 1 "array $array_id has $tasks tasks, not 4"

deadline=$(( SECONDS + timeout_s ))
report_state=""
while [ $SECONDS -lt $deadline ]; do
    kill -0 "$slurmctld_pid" 2>/dev/null || die 1 "slurmctld exited while the jobs ran (see its log)"
    kill -0 "$slurmd_pid" 2>/dev/null || die 1 "slurmd exited while the jobs ran (see its log)"
    report_state="$(scontrol show job "$report_id" 2>/dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p')"
    case "$report_state" in PENDING|RUNNING|CONFIGURING|COMPLETING|"") sleep 2;; *) break;; esac
done
t_jobs=$SECONDS
case "$report_state" in PENDING|RUNNING|CONFIGURING|COMPLETING|"")
    die 1 "no report after ${timeout_s} s (report job $report_id: ${report_state:-unknown})";; esac

# The checks: every array task and the report ended with exit code 0, and the report.
fail=0
while read -r id st ec; do
    if [ "$st" != COMPLETED ] || [ "$ec" != 0:0 ]; then
        say "job $id: $st, exit code $ec"; fail=1
    fi
done < <(for j in $(squeue --noheader --states=all --array --jobs="$array_id,$report_id" --format=%i); do
    scontrol show job "$j" | tr ' ' '\n' | awk -F= -v id="$j" '
        $1 == "JobState" { st = $2 } $1 == "ExitCode" { ec = $2 } END { print id, st, ec }'; done)
python3 - "$site/results/report.json" <<'PY' || fail=1
import json, sys
try:
    r = json.load(open(sys.argv[1]))
except (OSError, ValueError) as e:
    sys.exit(f"slurm-check: no report: {e}")
rows = r["rows"]
failed = [x["name"] for x in rows if x["status"] != "ok"]
verdicts = {}
for v in r["verdicts"] or []:
    verdicts[v["verdict"]] = verdicts.get(v["verdict"], 0) + 1
print(f"slurm-check: report: {len(rows)} recordings, {len(failed)} failed, "
      f"{r['regressions']} regressed (verdicts {dict(sorted(verdicts.items()))})")
ok = len(rows) == 7 and not failed and r["regressions"] == 0 and verdicts == {"new": 5, "ok": 2}
if failed:
    print(f"slurm-check: failed: {', '.join(failed)}")
sys.exit(0 if ok else 1)
PY
[ -s "$site/results/report.md" ] || { say "no report.md"; fail=1; }
t_end=$SECONDS
say "took $(( t_end - t_start )) s: binary and install $(( t_installed - t_start )) s, node $(( t_node - t_installed )) s, manifest and baseline $(( t_manifest - t_node )) s, jobs $(( t_jobs - t_manifest )) s"
[ "$fail" = 0 ] || die 1 "the Slurm example did not run as documented"
say "ok"
