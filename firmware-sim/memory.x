/* QEMU mps2-an386 (Cortex-M4F): code in ZBT SSRAM1 at 0x0 (4 MiB). Its first 2 MiB are the
   "flash" the image runs from; the upper 2 MiB are the two 1 MiB basis slots the application
   writes with NOR semantics (enforced in software: QEMU's SSRAM accepts any write). Data in
   SSRAM2 at 0x20000000, limited to 64 KiB, the size of a small Cortex-M4 part, so the device
   tests prove that the core fits it; the machine itself has 4 MiB. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 2M
  SLOTS : ORIGIN = 0x00200000, LENGTH = 2M
  RAM   : ORIGIN = 0x20000000, LENGTH = 64K
}
REGION_ALIAS("FIXTURE", FLASH);
_part_flash_bytes = 4M;

INCLUDE slots.x
