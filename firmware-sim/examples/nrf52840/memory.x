/* nRF52840 without a SoftDevice or bootloader (the nRF52840 DK as it ships): 1 MiB of flash at
   0x0, 256 KiB of RAM at 0x20000000. The image gets the first 96 KiB of flash; the other 928 KiB
   are the two 464 KiB basis slots, in 4 KiB NVMC pages, that the application erases and programs
   through the NVMC and the solver reads in place. NOLOAD: flashing the image leaves them as they
   are, so an uploaded basis survives a reflash that erases only the pages it writes. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 96K
  SLOTS : ORIGIN = 0x00018000, LENGTH = 928K
  RAM   : ORIGIN = 0x20000000, LENGTH = 256K
}
REGION_ALIAS("FIXTURE", FLASH);
_part_flash_bytes = 1M;

INCLUDE slots.x
