# A pre-training mixture in the spirit of HPT's: many embodiments (Sawyer in Meta-World, six arms in
# robosuite, three in PyBullet, Panda in ManiSkill, Fetch in Gymnasium-Robotics), every dataset capped
# so that no embodiment dominates, images from every camera of each embodiment.
#   farm generate --recipe recipes/pretrain.yaml --workers 8 --out out/pretrain
# A quick look at the whole mixture first: add --episodes 2 --image-size 64.
name: pretrain
episodes: 200            # cap per env unless an entry says otherwise
image_size: 128
action_noise: 0.0
envs:
  - env: metaworld/sawyer/*        # all 50 tasks, one embodiment: fewer each
    episodes: 100
  - env: robosuite/*/Lift
  - env: robosuite/*/Stack
  - env: robosuite/*/PickPlaceCan
  - env: robosuite/*/Door
  - env: pybullet/*/pick-cube
  - env: pybullet/*/place-cube
  - env: maniskill/panda/*
  - env: gymnasium/fetch/*
