/* The sections every memory layout of firmware-sim adds to cortex-m-rt's link.x (each memory
   file INCLUDEs this one after its MEMORY block). A layout defines the regions FLASH (the
   application), SLOTS (the two basis slots), FIXTURE (where the device tests' reference artifact
   lies: FLASH itself, or memory outside the part standing for the host's copy) and RAM, and the
   symbol _part_flash_bytes, the size of the part's flash from ORIGIN(FLASH). */

/* The basis slots, before .bss rather than after: cortex-m-rt zeroes up to the location that
   follows .bss. NOLOAD: loading the image leaves them as they are. */
SECTIONS
{
  .slots (NOLOAD) : ALIGN(4096)
  {
    KEEP(*(.slots .slots.*));
  } > SLOTS
} INSERT BEFORE .bss;

/* The reference artifact of the device tests, where the layout puts it. */
SECTIONS
{
  .fixture : ALIGN(4)
  {
    *(.fixture .fixture.*);
  } > FIXTURE
} INSERT AFTER .rodata;

/* The application and both slots lie in the part's flash, and a slots array fills its region
   (so the firmware's slot size and the layout agree). Overflowing FLASH or SLOTS themselves is
   the linker's own "region overflowed" error. */
ASSERT(ORIGIN(SLOTS) >= ORIGIN(FLASH) + LENGTH(FLASH),
       "the basis slots overlap the application's flash");
ASSERT(ORIGIN(SLOTS) + LENGTH(SLOTS) <= ORIGIN(FLASH) + _part_flash_bytes,
       "the application and the two basis slots do not fit the part's flash");
ASSERT(SIZEOF(.slots) == 0 || SIZEOF(.slots) == LENGTH(SLOTS),
       "the .slots array does not fill the SLOTS region of memory.x");
