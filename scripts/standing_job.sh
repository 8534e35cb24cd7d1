#!/usr/bin/env bash
# The standing DFNet job (docs/dfnet.md#the-standing-job): generate a trials-like dataset, then train
# the GatedHeightDFNet on it; both resume from what they have written, so the same command continues
# the job after an interruption or in the next session.
#
#   scripts/standing_job.sh            # in the foreground
#   make standing-job                  # in the background, detached (survives the shell), log in $RUN/job.log
#
# Low priority and one thread (nice 19, OMP_NUM_THREADS=1): the machine is shared. One copy at a time
# (a lock in $RUN). The training data must be rendered the way the trials render (issue 27), so the
# generation waits for the denoised RGB commit ("render: denoised RGB"); STANDING_FORCE=1 skips that check.
set -euo pipefail
cd "$(dirname "$0")/.."

# The data comes in parts (one generation each, another seed: new scenes of the training objects;
# three parts of 48 samples at first, six from session 11, 24 from session 14: 50 epochs on the six
# had stopped improving), since a finished generation cannot grow; the first part's test split is the
# run's test split (the other parts' test scenes hold the novel objects, so they are never trained on).
DATA=${STANDING_DATA:-data/standing-trials}
# The run and its schedule. Since session 26: the shipped network continued on the D435's frames only,
# the trials' camera, with session 18's fine-tune schedule (scripts/standing_d435.json; the same at 5x
# the learning rate placed the glass worse). Session 25's run: the backbone reading the raw
# depth's height above the table (STANDING_RUN=runs/standing-height STANDING_CONFIG=scripts/standing_height.json,
# complete, level with the depth input). Before it: a wider GatedHeightDFNet from scratch (sessions 19-24, STANDING_RUN=runs/standing-wide
# STANDING_CONFIG=scripts/standing_job.json; its checkpoints went with session 24's machine at
# epoch 77, its evaluation still behind the shipped weights), and the depth-input continuation of
# the shipped network, runs/standing (60 epochs, scripts/standing_finetune.json).
RUN=${STANDING_RUN:-runs/standing-d435}
CONFIG=${STANDING_CONFIG:-scripts/standing_d435.json}
SCENES=${STANDING_SCENES:-12}
PERSPECTIVES=${STANDING_PERSPECTIVES:-2}
SEEDS=${STANDING_SEEDS:-$(seq -s " " 11 34)}
PY=.venv/bin/python
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE MUJOCO_GL=egl PYOPENGL_PLATFORM=egl

# With the kernel's autogroup scheduling (Linux's default), nice acts only inside a session's group:
# a detached job in a session of its own would still take a whole core's share from the shell's
# tests. Lowering the group's nice makes it yield for real (not every kernel has the file).
if [ -w /proc/self/autogroup ]; then echo 19 > /proc/self/autogroup 2>/dev/null || true; fi

mkdir -p "$RUN"
exec 9>"$RUN/.lock"
if ! flock -n 9; then
  echo "error: another standing job holds $RUN/.lock" >&2
  exit 1
fi

# (git's own --grep: `git log | grep -q` under pipefail fails on git's SIGPIPE when grep stops early)
if [ "${STANDING_FORCE:-0}" != 1 ] && [ -z "$(git log -1 -i --grep='^render: denoised rgb' --format=%h)" ]; then
  echo "error: the denoised-RGB render change has not landed (git log has no 'render: denoised RGB');" \
       "the training views must be rendered as the trials render them. STANDING_FORCE=1 overrides." >&2
  exit 1
fi

parts=()
for seed in $SEEDS; do
  part=$DATA; [ ${#parts[@]} -gt 0 ] && part=$DATA-s$seed
  echo "$(date -u +%FT%TZ) standing job: generation of $part ($SCENES scenes x $PERSPECTIVES views, seed $seed)"
  nice -n 19 "$PY" scripts/generate_dataset.py --preset trials --scenes "$SCENES" --perspectives "$PERSPECTIVES" \
    --seed "$seed" --workers 1 --out "$part"
  parts+=("$part")
done

# A run whose config names init_weights (or STANDING_INIT=W) starts from a copy of them taken when the
# run begins, so that a promotion during the run changes neither its start nor the lineage a model
# card counts from it; a config without them starts from scratch.
START=${STANDING_INIT:-$("$PY" -c 'import json, sys; print(json.load(open(sys.argv[1])).get("init_weights") or "")' "$CONFIG")}
init=()
if [ -n "$START" ]; then
  INIT=$RUN/init.safetensors
  if [ ! -e "$INIT" ]; then
    cp "$START" "$INIT.tmp" && mv "$INIT.tmp" "$INIT"
  fi
  init=(--init-weights "$INIT")
fi
echo "$(date -u +%FT%TZ) standing job: training in $RUN ($CONFIG) on ${parts[*]} (resumes from $RUN/checkpoints, else starts from ${INIT:-scratch})"
extra=(); [ ${#parts[@]} -gt 1 ] && extra=(--extra-data-roots "${parts[@]:1}")
nice -n 19 "$PY" scripts/train_dfnet.py --config "$CONFIG" --data-root "${parts[0]}" "${extra[@]}" "${init[@]}" \
  --out-dir "$RUN" --cache-dir "$RUN/cache" --threads 1 --num-workers 1 --no-progress
echo "$(date -u +%FT%TZ) standing job: done (the schedule in $CONFIG is complete)"
