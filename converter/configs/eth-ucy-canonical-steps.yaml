# Social-Transmotion, trajectory only, ETH-UCY (issue 16, R26): eth-ucy-canonical.yaml (canonical
# heading) with train.frame_steps [1, 2]: each training file is also read at twice the frame
# interval (every other distinct frame, both offsets), the same scenes walked twice as fast per
# frame. eth's file is this recipe's run with --seed 2; weights/README.md (R26) says how it was chosen.
base: eth-ucy-canonical.yaml
train:
  frame_steps: [1, 2]            # the recordings as they are, and at twice the frame interval
