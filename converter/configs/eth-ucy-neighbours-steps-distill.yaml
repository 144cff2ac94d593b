# Social-Transmotion, trajectory only, ETH-UCY (issue 16, R31): eth-ucy-neighbours-steps.yaml
# trained towards the mean prediction of three earlier runs (distillation): the loss is half the
# loss against the true futures and half the same loss against the teachers' mean. The teachers
# are those runs' checkpoints, paths relative to where train.py runs (the repository root in
# weights/README.md's commands): train them first with
#   train.py --config converter/configs/eth-ucy-neighbours-steps.yaml --fold zara1 --seed 0 --out runs/zara1-seed0
#   train.py --config converter/configs/eth-ucy-neighbours-steps.yaml --fold zara1 --seed 1 --out runs/zara1-seed1
#   train.py --config converter/configs/eth-ucy-neighbours-steps.yaml --fold zara1 --seed 0 --out runs/zara1-reverse \
#     --set train.time_reverse=true --set train.max_samples_per_epoch=3758
# zara1's file is this recipe's run with --seed 0; weights/README.md (R31) says how it was chosen.
base: eth-ucy-neighbours-steps.yaml
train:
  teachers: [runs/zara1-seed0/best.pt, runs/zara1-seed1/best.pt, runs/zara1-reverse/best.pt]
  distill_weight: 0.5            # half truth, half the teachers' mean
