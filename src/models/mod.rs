//! The networks.

pub mod contact_graspnet;
