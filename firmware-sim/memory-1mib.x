/* The 1 MiB-flash profile (feature `flash-1mib`) on QEMU mps2-an386 (Cortex-M4F): the flash of
   an nRF52840 or STM32F405, 1 MiB at 0x0 in ZBT SSRAM1, split as the nRF52840 board example
   splits it: the application in the first 256 KiB, the two 384 KiB basis slots (4 KiB pages,
   NOR semantics enforced in software) in the other 768 KiB. RAM: 256 KiB of SSRAM2. The device
   tests' reference artifact is the host's copy that the scripted link uploads, so it lies
   outside the part, in SSRAM1 above its 1 MiB. */
MEMORY
{
  FLASH   : ORIGIN = 0x00000000, LENGTH = 256K
  SLOTS   : ORIGIN = 0x00040000, LENGTH = 768K
  FIXTURE : ORIGIN = 0x00100000, LENGTH = 3M
  RAM     : ORIGIN = 0x20000000, LENGTH = 256K
}
_part_flash_bytes = 1M;

INCLUDE slots.x
