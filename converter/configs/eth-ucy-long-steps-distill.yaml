# Social-Transmotion, trajectory only, ETH-UCY (issue 16, R33): eth-ucy-long-steps.yaml trained
# towards the mean prediction of three earlier hotel runs that read the recordings at twice the
# frame interval (distillation): the loss is half the loss against the true futures and half the
# same loss against the teachers' mean. The teachers are those runs' checkpoints, paths relative
# to where train.py runs (the repository root in weights/README.md's commands): train them first with
#   train.py --config converter/configs/eth-ucy-long-steps.yaml --fold hotel --seed 0 --out runs/hotel-seed0
#   train.py --config converter/configs/eth-ucy-aug-steps.yaml --fold hotel --seed 0 --out runs/hotel-aug-seed0
#   train.py --config converter/configs/eth-ucy-aug-steps.yaml --fold hotel --seed 1 --out runs/hotel-aug-seed1
# hotel's file is this recipe's run with --seed 0; weights/README.md (R33) says how it was chosen.
base: eth-ucy-long-steps.yaml
train:
  teachers: [runs/hotel-seed0/best.pt, runs/hotel-aug-seed0/best.pt, runs/hotel-aug-seed1/best.pt]
  distill_weight: 0.5            # half truth, half the teachers' mean
