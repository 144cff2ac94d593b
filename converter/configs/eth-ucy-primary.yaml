# Social-Transmotion, trajectory only, ETH-UCY, canonical heading and the loss on the primary
# alone (issue 16, R20): eth-ucy-canonical.yaml with train.neighbour_loss_weight 0. Over 15 epochs
# it was better on eth's validation than the all-agent loss (two seeds against three); over these
# 60 epochs it was worse on eth and zara1, so no shipped file uses it (weights/README.md, R20).
# Kept so that those two runs can be repeated exactly.
base: eth-ucy-canonical.yaml
train:
  neighbour_loss_weight: 0.0     # the loss on the primary alone (R20)
