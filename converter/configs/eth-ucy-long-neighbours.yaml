# Social-Transmotion, trajectory only, ETH-UCY, the long schedule with twice the weight on the
# other agents' loss (issue 16, R22): eth-ucy-long.yaml with train.neighbour_loss_weight 2.
# weights/README.md says on which folds it beat the long recipe and ships.
base: eth-ucy-long.yaml
train:
  neighbour_loss_weight: 2.0     # the other agents' loss at twice the primary's weight (R22)
