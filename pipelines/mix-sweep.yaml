# Give training chair 0 the legs of chairs 1 to 4, one job per donor.
#   spaghetti pipeline run pipelines/mix-sweep.yaml
recipe: ../scripts/mix_parts.rhai
inputs:
  values: [1, 2, 3, 4]
parameter: donor
parameters:
  base: 0
  below: -0.2
  resolution: 256
concurrency: 2
retries: 1
output: ../spaghetti-data/pipelines/mix-sweep
