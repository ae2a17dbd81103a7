//! The human advisor node: a page in the browser where a person advises a run in the simulated
//! advisor's place. The advisor service still judges each state (cluster, oracle action) and
//! keeps the run's PPR table; the node only asks the person and says what they pressed.
//!
//! Modules:
//! - [`seat`]: one run's pace, keys and presence, and when a step is answered (no I/O).
//! - [`hub`]: the seats, the advisor's open queries and the pages, under one lock.
//! - [`page`]: the HTTP routes and the page's WebSocket.
//! - [`web`]: token, listener and URL, shared with the launcher's dashboard.
//! - [`node`]: the `bpa human` process.

#![warn(missing_docs)]

pub mod hub;
pub mod node;
pub mod page;
pub mod seat;
pub mod web;
