/* nRF51822 of the BBC micro:bit, as `qemu-system-arm -machine microbit` emulates it: a
   Cortex-M0 (ARMv6-M, the RP2040's instruction set) with 256 kB flash. Its RAM is raised
   from the nRF51822's 16 kB to 32 kB (`-global nrf51-soc.sram-size=32768`, which
   `crates/echolock-board/tests/qemu.rs` passes): the vector starts the board on the stack,
   and that start path (settings, plan, the controller's tables and state, built and moved
   by value) needs about 18 kB of stack with the six-state amplitude tracker. The chip this
   stands in for, the RP2040, has 264 kB. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
