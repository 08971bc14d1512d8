# The `paper` preset: the reference implementation's sizes (a GPU run).
model:
  dim_z: 256
  parts: 16
  dim_h: 512
  decomposition:
    Transformer:
      layers: 4
      heads: 8
  symmetric: true
  mixing: true
  mixing_layers: 4
  mixing_heads: 4
  center_frequencies: 0
  d_pe: 256
  occupancy_layers: 6
  occupancy_heads: 8
  ffn_ratio: 2
  head_hidden: [512, 512, 1024, 512, 512]
  head_skip: 2
  pe_frequency: 30.0
loss:
  gmm_weight: 1.0
  latent_weight: 0.0001
  disentangle: true
  dis_min_parts: 4
  dis_max_parts: 12
  dis_fraction: 1.0
  augment_scale: 0.2
  augment_translate: 0.3
  augment_rotate: 0.0
steps: 500000
batch_shapes: 18
occupancy_points: 6000
interior_points: 3000
lr: 0.0001
latent_lr: 0.0001
warmup: 1000
final_lr_fraction: 0.05
seed: 1
# bf16 products with f32 sums where the CPU has AVX-512 BF16 (f32 elsewhere): faster steps.
precision: bf16
