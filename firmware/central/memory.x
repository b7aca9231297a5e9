/* nRF52832 (QFAA, as on the Laird BL652): 512 KiB flash, 64 KiB RAM.
   nrf-sdc links the SoftDevice Controller into this image, so the application
   owns all of flash and RAM (no separate SoftDevice region as with S132).
   The controller's RAM is a `Mem<N>` static inside .bss (see docs/firmware.md). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 512K
  RAM   : ORIGIN = 0x20000000, LENGTH = 64K
}
