//! hand (in progress)
