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
srb-rollout walk_steer --plan "$PLANS/steer_path.toml" --seed 2 \
    -o $OUT/path.npz --video $OUT/path_srb.mp4
mmik retarget $OUT/path.npz -o $OUT/path_fullbody.npz --deltas walk_steer \
    --video $OUT/path_fullbody.mp4
python -m trainers.plan_plot $OUT/path.npz "$PLANS/steer_path.toml" -o $OUT/path_plot.png
srb-rollout walk_push --plan "$PLANS/walk_run_walk.toml" --seed 0 \
    --env-kwargs '{"pushes": null}' \
    -o $OUT/walk_run_walk.npz --video $OUT/walk_run_walk_srb.mp4
mmik retarget $OUT/walk_run_walk.npz -o $OUT/walk_run_walk_fullbody.npz --deltas walk_push \
    --video $OUT/walk_run_walk_fullbody.mp4 --still $OUT/walk_run_walk_still.png --still-start 3.2
python -m trainers.plan_plot $OUT/walk_run_walk.npz "$PLANS/walk_run_walk.toml" \
    -o $OUT/walk_run_walk_plot.png
srb-rollout walk_steer --plan "$PLANS/steer_jump_walk.toml" --seed 0 \
    -o $OUT/steer_jump_walk.npz --video $OUT/steer_jump_walk_srb.mp4
mmik retarget $OUT/steer_jump_walk.npz -o $OUT/steer_jump_walk_fullbody.npz \
    --video $OUT/steer_jump_walk_fullbody.mp4 --still $OUT/steer_jump_walk_still.png \
    --still-start 3.9
python -m trainers.plan_plot $OUT/steer_jump_walk.npz "$PLANS/steer_jump_walk.toml" \
    -o $OUT/steer_jump_walk_plot.png
srb-rollout walk_steer --plan "$PLANS/steer_run_walk.toml" --seed 1 \
    -o $OUT/steer_run_walk.npz --video $OUT/steer_run_walk_srb.mp4
mmik retarget $OUT/steer_run_walk.npz -o $OUT/steer_run_walk_fullbody.npz \
    --video $OUT/steer_run_walk_fullbody.mp4 --still $OUT/steer_run_walk_still.png \
    --still-start 7.6
python -m trainers.plan_plot $OUT/steer_run_walk.npz "$PLANS/steer_run_walk.toml" \
    -o $OUT/steer_run_walk_plot.png
echo "outputs: $OUT/{path,walk_run_walk,steer_jump_walk,steer_run_walk}_{srb,fullbody}.mp4, $OUT/*_plot.png, $OUT/*_still.png"
