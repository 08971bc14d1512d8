//! Data: procedural part-labelled shapes, data-set folders and training-sample preparation.

pub mod dataset;
pub mod prepare;
pub mod samples;
pub mod synth;
