#![no_main]
//! Fuzz target: see `seeswitch_store_log::fuzzing::log_segment`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| seeswitch_store_log::fuzzing::log_segment(data));
