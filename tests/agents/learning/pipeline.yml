# Every stage of the pipeline at the smallest size (test_learn.py): a few train reaches distilled
# with DART and one DAgger round into a small network, one DAgger round with MPC labels on fresh
# reaches, scored on 5 validation reaches and 3 test reaches. A check of the stages, not a good policy: a dozen
# reaches do not generalize to new ones (experiments/recipes/tiny.yml is the smallest recipe
# that beats the reference).
seed: 0
hidden: [64, 64]
distill:
  reaches: 12
  noise: [0.0, 1.0, 3.0]
  epochs: 30
  dagger_rounds: 1
fresh:
  reaches: 2
  rounds: 1
  noise: [0.0]
validation_reaches: 5
test_reaches: 3
