#!/usr/bin/env bash
# Steering and transitions between controllers (docs/steering.md), into out/steering/:
#   1. walk_steer along a path of headings (scripts/plans/steer_path.toml): the SRB
#      rollout and video, the full body (MMIK with walk_steer's deltas), and the plot of
#      commanded against actual heading and speed;
#   2. walk -> run -> walk (scripts/plans/walk_run_walk.toml) with the shipped
#      body-anchored walk_push and run, blended over 1 s each way, each on its own
#      phase clock: the same outputs
#      (MMIK blends both clips and both policies' deltas with the SRB's weight);
#   3. walk_steer -> jump_steer -> walk_steer along headings
#      (scripts/plans/steer_jump_walk.toml), switched at matched gait events: the same.
#   4. walk_steer -> run_steer -> walk_steer along headings
#      (scripts/plans/steer_run_walk.toml), blended over 1 s each way: the same.
# Seeds are ones the policies stand through; docs/steering.md gives the statistics.
source "$(dirname "$0")/_venv.sh"
PLANS=scripts/plans  # (the set-up above leaves us at the repository root)
OUT=out/steering
mkdir -p "$OUT"

# One plan's demo: plan_demo PLAN FIRST_CONTROLLER SEED STILL_START_S DELTAS [ROLLOUT ARGS]
# writes $OUT/PLAN_{srb,fullbody}.mp4, PLAN_plot.png and, unless STILL_START_S is "-",
# PLAN_still.png (five frames from that time). DELTAS "-": each controller's own.
plan_demo() {
    local plan=$1 first=$2 seed=$3 still_s=$4 deltas=$5
    shift 5
    local base=$OUT/$plan mmik_args=()
    [ "$still_s" != "-" ] && mmik_args+=(--still "${base}_still.png" --still-start "$still_s")
    [ "$deltas" != "-" ] && mmik_args+=(--deltas "$deltas")
    srb-rollout "$first" --plan "$PLANS/$plan.toml" --seed "$seed" "$@" \
        -o "$base.npz" --video "${base}_srb.mp4"
    mmik retarget "$base.npz" -o "${base}_fullbody.npz" --video "${base}_fullbody.mp4" \
        "${mmik_args[@]}"
    python -m trainers.plan_plot "$base.npz" "$PLANS/$plan.toml" -o "${base}_plot.png"
}

plan_demo steer_path walk_steer 2 - walk_steer
plan_demo walk_run_walk walk_push 0 3.2 walk_push --env-kwargs '{"pushes": null}'
plan_demo steer_jump_walk walk_steer 0 3.9 -
plan_demo steer_run_walk walk_steer 1 7.6 -
echo "outputs: $OUT/{steer_path,walk_run_walk,steer_jump_walk,steer_run_walk}_{srb,fullbody}.mp4, $OUT/*_plot.png, $OUT/*_still.png"
