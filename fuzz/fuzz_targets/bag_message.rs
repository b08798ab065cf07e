#![no_main]
//! Fuzz target: see `seeswitch_server::fuzzing::bag_message`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| seeswitch_server::fuzzing::bag_message(data));
