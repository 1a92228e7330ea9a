//! Bag-of-visual-words baseline (the retrieval DPV-SLAM uses, DBoW2 with ORB):
//!
//! * [`OrbExtractor`]: ORB as `cv::ORB::create()` (500 features, 8 levels, scale 1.2, FAST 20,
//!   Harris ranking, intensity-centroid angle, learned rotated-BRIEF pattern);
//! * [`Vocabulary`]: hierarchical k-majority tree (k = 10, L = 5 by default) with tf-idf weights,
//!   saved in a versioned binary file;
//! * [`BowDatabase`]: inverted file with DBoW2's L1 score `1 − ½‖v/|v| − w/|w|‖₁`;
//! * [`eval::eval_vpr`]: recall@1/5/10 on image folders; [`cli`]: clap arguments for the binary.

pub mod bow;
pub mod cli;
pub mod database;
mod error;
pub mod eval;
pub mod fast;
mod gray;
pub mod kmajority;
pub mod orb;
mod pattern;
pub mod vocabulary;

pub use bow::{BowVector, l1_score};
pub use database::{BowDatabase, BowHit};
pub use error::BovwError;
pub use eval::eval_vpr;
pub use gray::GrayImage;
pub use loopd_index::vpr::Recall;
pub use orb::{Descriptor, Keypoint, OrbExtractor, OrbFeatures, OrbParams, hamming};
pub use vocabulary::{Node, Vocabulary, VocabularyParams};
