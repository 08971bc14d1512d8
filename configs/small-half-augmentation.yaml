# The `small` preset as it was before 2026-12-18 (no part-move pass), with half the similarity augmentation (README, "Model status": passes the part-metric targets, but a part moved alone is followed less often, so it is not bundled).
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
  dis_min_parts: 4
  dis_max_parts: 12
  dis_fraction: 0.5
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
