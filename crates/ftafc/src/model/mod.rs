//! The plant class of docs/method.md §1 with the paper's plants, the reference signals, and the expression language of scenario files.

pub mod expr;
pub mod plant;
pub mod reference;
