//! Wire protocol between the echolock board and the host (issue 6).
#![no_std]
