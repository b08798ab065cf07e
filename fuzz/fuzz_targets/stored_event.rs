#![no_main]
//! Fuzz target: see `seeswitch_server::fuzzing::stored_event`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| seeswitch_server::fuzzing::stored_event(data));
