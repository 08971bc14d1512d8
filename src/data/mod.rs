//! Data: procedural part-labelled shapes, data-set folders, broken copies of them with known
//! truth, and training-sample preparation.

pub mod dataset;
pub mod degrade;
pub mod prepare;
pub mod samples;
pub mod synth;
