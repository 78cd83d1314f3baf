/* The 1 MiB-flash profile (feature `flash-1mib`) on QEMU mps2-an386 (Cortex-M4F): the flash of
   an nRF52840 or STM32F405, 1 MiB at 0x0 in ZBT SSRAM1, split as the nRF52840 board example
   splits it: the application in the first 96 KiB, the two 464 KiB basis slots (116 pages of
   4 KiB each, NOR semantics enforced in software: a k = 16 fourrooms basis and its header page)
   in the other 928 KiB. RAM: 256 KiB of SSRAM2. The device
   tests' reference artifact is the host's copy that the scripted link uploads, so it lies
   outside the part, in SSRAM1 above its 1 MiB. */
MEMORY
{
  FLASH   : ORIGIN = 0x00000000, LENGTH = 96K
  SLOTS   : ORIGIN = 0x00018000, LENGTH = 928K
  FIXTURE : ORIGIN = 0x00100000, LENGTH = 3M
  RAM     : ORIGIN = 0x20000000, LENGTH = 256K
}
_part_flash_bytes = 1M;

INCLUDE slots.x
