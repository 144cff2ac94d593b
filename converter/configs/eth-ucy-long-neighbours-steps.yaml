# Social-Transmotion, trajectory only, ETH-UCY (issue 16, R25): eth-ucy-long-neighbours.yaml (120
# epochs, twice the weight on the other agents' loss) with train.frame_steps [1, 2]: each training
# file is also read at twice the frame interval (every other distinct frame, both offsets), the
# same scenes walked twice as fast per frame. weights/README.md says which fold ships it.
base: eth-ucy-long-neighbours.yaml
train:
  frame_steps: [1, 2]            # the recordings as they are, and at twice the frame interval (R25)
