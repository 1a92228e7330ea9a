#![no_main]
//! `loopd::fuzz::config` under libFuzzer.
libfuzzer_sys::fuzz_target!(|data: &[u8]| loopd::fuzz::config(data));
