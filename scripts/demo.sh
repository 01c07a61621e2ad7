#!/usr/bin/env bash
# Set up .venv if needed, then run the main job on the built-in data:
#   1. the reference SRB motions of the DeepMimic walk, run and jump (plots);
#   2. the shipped walk policy, trained on flat ground only, walking 10 s over a
#      height field while being pushed (rollout file + video of the SRB);
#   3. momentum-mapped IK back to the full body (npz + BVH + video).
# Outputs go to out/. Episode seed 0 is one the policy survives; docs/robustness.md
# gives the survival statistics over seeds.
source "$(dirname "$0")/_venv.sh"
srb-ref walk run jump --out-dir out/reference
ENV_KWARGS='{"terrain": {"kind": "heightfield", "amplitude_m": 0.05},
             "pushes": {"force_n": 100, "duration_s": 0.2, "interval_s": 3.0}}'
srb-rollout walk --seconds 10 --seed 0 --env-kwargs "$ENV_KWARGS" \
    -o out/demo/walk_rollout.npz --video out/demo/walk_srb.mp4
mmik retarget out/demo/walk_rollout.npz -o out/demo/walk_fullbody.npz \
    --deltas walk \
    --video out/demo/walk_fullbody.mp4
echo "outputs: out/reference/*.png, out/demo/walk_srb.mp4, out/demo/walk_fullbody.{npz,bvh,mp4}"
