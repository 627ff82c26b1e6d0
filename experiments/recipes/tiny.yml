# A tiny learning run, in about a minute: the plans of 100 train reaches replayed (no DART
# noise, no DAgger round), their residuals from phase 0.9 on (zero before: the reference's own
# action) distilled into a small network that sees only the phase and the reference's torque
# rate u*_i, and has no linear feedback; scored on 20 validation reaches and, once at the end,
# on the first 200 test reaches (a fifth of the split, to stay quick). What a hundred
# reaches teach in common is how the optimum ends a reach (its torque settles), not the
# task's own residual before it (thousands of reaches do, reach-best.yml). The settings were
# chosen on held-out train reaches (200-299). `mybot learn experiments/recipes/tiny.yml
# --out DIR` runs it.
seed: 0
hidden: [64, 64]
inputs: [phase, reference_torque_rate]
feedback: false
label_from_phase: 0.9
distill:
  reaches: 100
  noise: [0.0]
  epochs: 150
  dagger_rounds: 0
validation_reaches: 20
test_reaches: 200
