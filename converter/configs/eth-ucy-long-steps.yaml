# Social-Transmotion, trajectory only, ETH-UCY (issue 16, R27): eth-ucy-long.yaml (120 epochs) with
# train.frame_steps [1, 2]: each training file is also read at twice the frame interval (every
# other distinct frame, both offsets), the same scenes walked twice as fast per frame. The hotel
# and zara2 files are this recipe's runs (seed 0); weights/README.md (R27) says how they were chosen.
base: eth-ucy-long.yaml
train:
  frame_steps: [1, 2]            # the recordings as they are, and at twice the frame interval
