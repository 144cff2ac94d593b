# Social-Transmotion, trajectory only, ETH-UCY, canonical heading and twice the weight on the
# other agents' loss (issue 16, R21): eth-ucy-canonical.yaml with train.neighbour_loss_weight 2.
# Over these 60 epochs it beat the canonical recipe on all of zara1's validation samples (ADE and
# FDE) and not on eth's; weights/README.md says which fold ships it.
base: eth-ucy-canonical.yaml
train:
  neighbour_loss_weight: 2.0     # the other agents' loss at twice the primary's weight (R21)
