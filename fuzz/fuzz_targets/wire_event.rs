#![no_main]
//! Fuzz target: see `seeswitch_server::fuzzing::wire_event`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| seeswitch_server::fuzzing::wire_event(data));
