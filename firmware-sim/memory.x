/* QEMU mps2-an386 (Cortex-M4F): code in ZBT SSRAM1 at 0x0 (4 MiB, "flash" here), data in
   SSRAM2 at 0x20000000. RAM is limited to 64 KiB, the size of a small Cortex-M4 part, so
   the device tests prove that the core fits it; the machine itself has 4 MiB. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 64K
}
