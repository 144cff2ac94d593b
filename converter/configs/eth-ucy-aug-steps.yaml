# Social-Transmotion, trajectory only, ETH-UCY (issue 16, R26): eth-ucy-aug.yaml with
# train.frame_steps [1, 2]: each training file is also read at twice the frame interval (every
# other distinct frame, both offsets), the same scenes walked twice as fast per frame. R26's hotel
# and zara2 files were this recipe's runs with --seed 1, until R27's 120-epoch runs
# (eth-ucy-long-steps.yaml) replaced them; weights/README.md says how each was chosen.
base: eth-ucy-aug.yaml
train:
  frame_steps: [1, 2]            # the recordings as they are, and at twice the frame interval
