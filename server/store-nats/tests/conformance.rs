//! The store conformance suite against a 3-node R3 JetStream cluster on loopback, started
//! once for this test binary. Each case gets a stream and object store of its own, deleted
//! after it.

mod common;

use std::sync::Arc;

use seeswitch_store::conformance::{small_limits, Backend};
use seeswitch_store_nats::NatsStore;

fn nats() -> Backend<NatsStore> {
    let stream = common::fresh_stream();
    let store = common::open(&stream, small_limits());
    Backend::new(Arc::new(store), common::cleanup(&stream))
}

seeswitch_store::conformance_suite!(nats_store, nats);
