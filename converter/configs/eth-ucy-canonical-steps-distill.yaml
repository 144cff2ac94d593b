# Social-Transmotion, trajectory only, ETH-UCY (issue 16, R30): eth-ucy-canonical-steps.yaml
# trained towards the mean prediction of four earlier runs of that recipe (distillation): the loss
# is half the loss against the true futures and half the same loss against the teachers' mean.
# The teachers are those runs' checkpoints, paths relative to where train.py runs (the repository
# root in weights/README.md's commands): train them first with
#   train.py --config converter/configs/eth-ucy-canonical-steps.yaml --fold eth --seed K --out runs/eth-seedK
# for K = 0, 1, 2, 3. eth's file is this recipe's run with --seed 2; weights/README.md (R30) says
# how it was chosen.
base: eth-ucy-canonical-steps.yaml
train:
  teachers: [runs/eth-seed0/best.pt, runs/eth-seed1/best.pt, runs/eth-seed2/best.pt, runs/eth-seed3/best.pt]
  distill_weight: 0.5            # half truth, half the teachers' mean
