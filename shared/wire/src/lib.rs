//! skyclock's wire: every iceoryx2 message type of the pipeline, the service-name scheme, the
//! QoS, and thin helpers that open the services, defined once so that every process agrees.
//!
//! It carries plain numbers only: it must not depend on the physics crates (sky, photons,
//! correlate). Messages are `#[repr(C)]` + `ZeroCopySend` with a stable `type_name`.
//!
//! ```
//! use skyclock_wire::{names, qos::PubSubQos, BatchHeader, Channel, LinkId, Party, RunId};
//!
//! let run = RunId::new("r42").unwrap();
//! let link = LinkId::new("gs0-sat12").unwrap();
//! assert_eq!(
//!     names::batch(&run, &link, Party::B, Channel::Remote).unwrap(),
//!     "skyclock/r42/link/gs0-sat12/b/remote"
//! );
//! // What a batch publisher preallocates in shared memory, for u64 timestamps.
//! assert_eq!(PubSubQos::BATCH.publisher_payload_bytes(8), 10 << 20);
//! let header = BatchHeader { run_id: run, link_id: link, party: Party::B.code(), ..Default::default() };
//! assert_eq!(header.party().unwrap(), Party::B);
//! ```
#![deny(missing_docs)]

pub mod clock;
pub mod error;
pub mod ids;
pub mod msg;
pub mod names;
pub mod ports;
pub mod qos;
pub mod simtime;

pub use error::{CodeError, NameError, PortError};
pub use ids::{validate_id, Channel, Label, LinkId, NodeName, Party, RunId, LABEL_CAPACITY};
pub use msg::split_span;
pub use msg::{
    BatchHeader, BridgeBeaconMsg, CompactBatchHeader, CompactKind, LinkStateMsg, LinkStateQuery,
    LinkStateReply, QueryStatus, SessionMsg, SyncEstimateMsg, SyncReason, SyncStatus, TimescaleMsg,
    TruthMsg, T_BIN_INFINITE_PS,
};
