# The lineage of the shipped reach-best (experiments/policies/reach-best) as one learning run:
# members distilled from the first 2000 train reaches (DART noise 0, 1 and 3 Nm/s, 20 epochs,
# then 2 DAgger rounds with plan labels), each continued by DAgger on the next 500 train
# reaches with MPC labels (2 rounds), combined into an ensemble of 6, then DAgger with MPC
# labels on the (at most 100) of the next 1600 train reaches where the ensemble meets a joint
# range, anchored by its own labels on 1500 others (3 rounds), and scored on the 200
# validation reaches. The shipped ensemble's members came from separate runs (three of them
# without the fresh-reach rounds, one distilled from 1000 reaches); here every member is a
# seed of the same stages. It takes hours: `mybot learn experiments/recipes/reach-best.yml
# --out DIR --workers N` (or --cluster ADDRESS), and the same command resumes it.
seed: 0
members: 6
hidden: [256, 256]
residual_scale: 8.0
batch_size: 256
distill:
  reaches: 2000
  noise: [0.0, 1.0, 3.0]
  epochs: 20
  learning_rate: 1.0e-3
  dagger_rounds: 2
  dagger_beta: 0.5
  dagger_epochs: 8
  dagger_learning_rate: 3.0e-4
fresh:
  reaches: 500
  rounds: 2
  noise: [0.0, 1.0]
  epochs: 8
  learning_rate: 3.0e-4
hard:
  screen: 1600
  hard: 100
  anchors: 1500
  rounds: 3
  epochs: 6
  learning_rate: 1.0e-4
validation_reaches: 200
