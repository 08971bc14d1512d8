# The `small` preset with the part-mixing pass (`loss.mix_fraction`): a quarter of each
# shape's occupancy points, and as many of its partner's, decoded from its parts on one side of
# a random direction and the partner's on the other, so that donated parts keep their surface
# (docs/experiments.md).
model:
  dim_z: 128
  parts: 16
  dim_h: 128
  decomposition:
    Mlp:
      hidden: 256
  symmetric: true
  mixing: true
  mixing_layers: 2
  mixing_heads: 4
  center_frequencies: 4
  d_pe: 128
  occupancy_layers: 3
  occupancy_heads: 4
  ffn_ratio: 2
  head_hidden: [128, 128]
  head_skip: null
  pe_frequency: 30.0
loss:
  gmm_weight: 1.0
  latent_weight: 0.0001
  disentangle: true
  dis_min_parts: 2
  dis_max_parts: 12
  dis_fraction: 0.4
  dis_interior: 0.25
  move_shift: 0.15
  move_fraction: 0.25
  mix_fraction: 0.25
  augment_scale: 0.1
  augment_translate: 0.15
  augment_rotate: 0.0
steps: 8000
batch_shapes: 16
occupancy_points: 1000
interior_points: 500
lr: 0.001
latent_lr: 0.01
warmup: 100
final_lr_fraction: 0.05
seed: 1
# bf16 products with f32 sums where the CPU has AVX-512 BF16 (f32 elsewhere): faster steps.
precision: bf16
