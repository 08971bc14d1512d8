# Invert every procedural chair in examples/chairs (one job each), saving each as a shape in
# the store and exporting GLB + PNG + part set under the output folder.
#   spaghetti pipeline run pipelines/invert-folder.yaml
recipe: ../scripts/invert.rhai
inputs:
  glob: ../examples/chairs/*.ply
parameter: mesh
parameters:
  seed: 0
  resolution: 256
concurrency: 2
retries: 1
output: ../spaghetti-data/pipelines/invert-folder
