# One env per simulator family, two episodes each, small images: the quickest end-to-end check.
#   farm generate --recipe recipes/smoke.yaml --workers 2 --out out/smoke && farm verify out/smoke
name: smoke
episodes: 2
image_size: 64
envs:
  - env: metaworld/sawyer/reach-v3
  - env: robosuite/panda/Lift
  - env: pybullet/kuka/pick-cube
  - env: maniskill/panda/PickCube-v1
  - env: gymnasium/fetch/reach
