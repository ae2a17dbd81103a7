//! The environments an actor steps and an advisor plans in.
//!
//! Owns: the [`env::Environment`] trait and [`env::make_env`], CartPole ([`cartpole`], gymnasium's
//! dynamics) and the robot navigation domain ([`navigation`], rapier2d physics, ray-cast sensors,
//! the 64×64 top-down image, layouts in `layouts/`) and its decision rule ([`decide`]: the
//! authors' robot drives straight until an obstacle is near), and each environment's expert
//! ([`expert`]: the CartPole state feedback, the navigation planner, and the states it visits).
//! Depends on the protocol only, for the
//! environment facts (`bpa_protocol::env_facts`) and the generator: no networking, no model.

#![warn(missing_docs)]

pub mod cartpole;
pub mod decide;
pub mod env;
pub mod expert;
pub mod navigation;
