//! `handover`: a real-time controller that lets a robot arm hand an object
//! to a person. See ARCHITECTURE.md for the bird's-eye view.

pub mod app;
pub mod arm;
pub mod camera;
pub mod commands;
pub mod config;
pub mod domain;
pub mod dump;
pub mod eval;
pub mod fusion;
pub mod hand;
pub mod hand_judge;
pub mod hil;
pub mod image_score;
pub mod latency;
pub mod model_file;
pub mod msgs;
pub mod rng;
pub mod runtime;
pub mod sim;
pub mod sources;
pub mod stats;
pub mod time;
pub mod torque;
pub mod training_windows;
pub mod vision;
pub mod voc;
