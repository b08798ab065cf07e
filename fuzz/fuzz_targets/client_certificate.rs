#![no_main]
//! Fuzz target: see `seeswitch_server::fuzzing::client_certificate`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| seeswitch_server::fuzzing::client_certificate(data));
