//! The Rerun SDK as the `.rrd` writer uses it, under the names of the `rerun` crate
//! (`rerun::Points3D`, `rerun::components::Color`, …): `re_sdk` (the recording stream,
//! `log`, `external`) and `re_sdk_types` (archetypes, components, datatypes), the two
//! crates the `rerun` crate's `sdk` feature re-exports. Depending on them directly leaves
//! out what the `rerun` crate always brings besides (its server client, with rustls and
//! aws-lc-sys): a shorter first build, the same `.rrd` files.

pub use re_sdk::*;
pub use re_sdk_types::archetypes::*;
pub use re_sdk_types::components::{Color, MediaType, TextLogLevel};
pub use re_sdk_types::datatypes::Rgba32;
pub use re_sdk_types::{components, datatypes};
