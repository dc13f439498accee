//! The one integration-test binary of the workspace (one link step, as in ripgrep).

mod ci_contract;
mod mcap_interop;
mod pipelines;
