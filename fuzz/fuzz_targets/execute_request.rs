#![no_main]
//! Fuzz target: see `seeswitch_server::fuzzing::execute_request`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| seeswitch_server::fuzzing::execute_request(data));
