/* nRF51822 of the BBC micro:bit, as `qemu-system-arm -machine microbit` emulates it:
   a Cortex-M0 (ARMv6-M, the RP2040's instruction set) with 256 kB flash and 16 kB RAM. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 16K
}
