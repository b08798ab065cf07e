#![no_main]
//! Fuzz target: see `seeswitch_server::fuzzing::recording_chunk`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| seeswitch_server::fuzzing::recording_chunk(data));
