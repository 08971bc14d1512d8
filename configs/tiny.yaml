# The `tiny` preset: seconds of training, for tests. Every size and weight is here.
model:
  dim_z: 32
  parts: 8
  dim_h: 32
  decomposition:
    Mlp:
      hidden: 64
  symmetric: true
  mixing: true
  mixing_layers: 1
  mixing_heads: 2
  center_frequencies: 4
  d_pe: 32
  occupancy_layers: 2
  occupancy_heads: 2
  ffn_ratio: 2
  head_hidden: [64, 64]
  head_skip: null
  pe_frequency: 8.0
loss:
  gmm_weight: 0.1
  latent_weight: 0.0001
  disentangle: true
  dis_min_parts: 2
  dis_max_parts: 7
  dis_fraction: 1.0
  move_shift: 0.1
  move_fraction: 0.25
  move_stretch: 0.5
  mix_fraction: 0.25
  augment_scale: 0.1
  augment_translate: 0.15
  augment_rotate: 0.0
steps: 1200
batch_shapes: 4
occupancy_points: 512
interior_points: 256
lr: 0.005
latent_lr: 0.01
warmup: 30
final_lr_fraction: 0.05
seed: 1
# bf16 products with f32 sums where the CPU has AVX-512 BF16 (f32 elsewhere): faster steps.
precision: bf16
