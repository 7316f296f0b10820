//! Board application logic and drivers (issue 6).
#![no_std]
