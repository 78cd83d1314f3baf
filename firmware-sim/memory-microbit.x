/* QEMU microbit (nRF51822, Cortex-M0, feature `microbit`): 256 KiB of flash at 0x0 in 1 KiB
   NVMC pages, 16 KiB of RAM at 0x20000000. The application, with the device tests' reference
   artifact (FIXTURE, in flash: the part has no other memory), gets the flash below the two
   basis slots; the slots take its top SLOTS bytes and are erased and programmed through the
   NVMC, which QEMU emulates with NOR semantics. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 176K
  SLOTS : ORIGIN = 0x0002C000, LENGTH = 80K
  RAM   : ORIGIN = 0x20000000, LENGTH = 16K
}
REGION_ALIAS("FIXTURE", FLASH);
_part_flash_bytes = 256K;

INCLUDE slots.x
