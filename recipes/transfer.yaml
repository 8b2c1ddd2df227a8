# The HPT paper's transfer experiment (docs/study.md):
#   farm study transfer --recipe recipes/transfer.yaml --out out/transfer            # full
#   farm study transfer --recipe recipes/transfer.yaml --out out/transfer-quick --quick
#
# Format (every key is checked on load; an unknown or missing one is an error naming it):
#   name, description        free text; name titles the report
#   workers: N               Ray simulator workers for generation and evaluation (--workers overrides)
#   image_size: PX           camera frame size of every dataset (the checkpoints see the same in evaluation)
#   train:                   `farm train` settings shared by every training run, as hpt.train.TrainConfig
#                            fields (model, encoder, batch_size, lr, weight_decay, warmup_steps, grad_clip,
#                            observation_horizon, action_horizon, num_blocks, head, pooling, threads, seed,
#                            device, ...); the study sets data, out, steps, init, freeze_trunk, no_trunk,
#                            val_every (steps/10) and save_every (steps/4, at least 50) itself
#   pretrain:
#     envs: [...]            generation recipe entries (generators/recipe.py, as `farm generate --recipe`):
#                            `- env: ID`, optionally with episodes, cameras, config, action_noise, ...
#                            No env of the held-out embodiment may appear here.
#     episodes: N            kept expert episodes per pre-training env (an entry's own `episodes` wins)
#     steps: N               pre-training steps (every pre-training run has the same)
#     scaling: [k, ...]      extra pre-training runs on the first k datasets (in the order listed here) for
#                            the scaling plot; the run on all of them is always made and is the one transferred
#   heldout:
#     embodiment: SIM/ROBOT  the embodiment transferred to (never in pretrain.envs)
#     tasks: [TASK, ...]     its tasks: one dataset, four training runs and one evaluation each
#     episodes: N            expert demonstrations per task (20-100 in the paper's setting)
#     steps: N               training steps of every variant (From-Scratch, No-Trunk, frozen, fine-tuned)
#     cameras: [CAM, ...]    optional; default: the embodiment's cameras
#   evaluation:
#     episodes: N            paired evaluation seeds per task, from the evaluation seed range
#     max_steps: N           optional step limit per episode (default: each task's own)
#   quick:                   what --quick replaces, with the same keys (sizes and budgets only: pretrain.envs,
#                            heldout.embodiment and heldout.tasks stay), e.g. quick: {pretrain: {steps: 100}}
#
# Seeds: demonstrations come from the generation range (from 0), evaluation episodes from the evaluation
# range (from 1000000), so no variant is ever scored on a seed it was trained on. Validation losses are on
# held-out training episodes; no setting here was chosen by an evaluation score.
#
# Pre-training mixture: 17 datasets of 10 embodiments whose experts are fast and reliable (docs/expert-success.md),
# listed so that the first 6 (the scaling point) already span 5 embodiments. Held out: the PyBullet UR5.
name: transfer
workers: 2
image_size: 64
train:
  model: small
  encoder: keypoints     # spatial-softmax keypoints: the cnn encoder's policies ignored where the cube was
                        # (docs/train.md, chosen on validation seeds of pick-cube)
  batch_size: 32
  lr: 0.0003
  threads: 1            # torch's intra-op threads spin on a busy 2-core machine; one degrades gracefully
pretrain:
  episodes: 30
  steps: 3000
  scaling: [6]
  envs:
    - env: pybullet/kuka/pick-cube
    - env: metaworld/sawyer/reach-v3
      cameras: [corner]
    - env: robosuite/panda/Lift
      cameras: [agentview]
    - env: gymnasium/fetch/pick-and-place
      cameras: [front]
    - env: pybullet/panda/pick-cube
    - env: robosuite/sawyer/Lift
      cameras: [agentview]
    - env: pybullet/kuka/place-cube
    - env: pybullet/panda/place-cube
    - env: metaworld/sawyer/push-v3
      cameras: [corner]
    - env: metaworld/sawyer/pick-place-v3
      cameras: [corner]
    - env: metaworld/sawyer/drawer-open-v3
      cameras: [corner]
    - env: gymnasium/fetch/push
      cameras: [front]
    - env: robosuite/ur5e/Lift
      cameras: [agentview]
    - env: robosuite/kinova3/Lift
      cameras: [agentview]
    - env: robosuite/iiwa/Lift
      cameras: [agentview]
    - env: robosuite/jaco/Lift
      cameras: [agentview]
    - env: metaworld/sawyer/button-press-topdown-v3
      cameras: [corner]
heldout:
  embodiment: pybullet/ur5
  tasks: [pick-cube, place-cube]
  episodes: 50
  steps: 1000
evaluation:
  episodes: 50
quick:
  image_size: 48
  pretrain: {episodes: 3, steps: 100}
  heldout: {episodes: 20, steps: 100}
  evaluation: {episodes: 10}
