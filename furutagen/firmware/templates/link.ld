/* @@BANNER@@ */
/* link.ld - memory of QEMU's @@MACHINE@@ (@@TARGET@@): code and constants in @@FLASH_NAME@@, data in
   @@RAM_NAME@@. For another board: the ORIGIN/LENGTH of its flash and RAM. */
MEMORY
{
  FLASH (rx)  : ORIGIN = @@FLASH_ORIGIN@@, LENGTH = @@FLASH_LENGTH@@
  RAM   (rwx) : ORIGIN = @@RAM_ORIGIN@@, LENGTH = @@RAM_LENGTH@@
}
ENTRY(Reset_Handler)
STACK_SIZE = 0x4000;

SECTIONS
{
  .text :
  {
    KEEP(*(.vectors))
    *(.text*)
    *(.rodata*)
    . = ALIGN(4);
  } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  _sidata = LOADADDR(.data);
  .data :
  {
    _sdata = .;
    *(.data*)
    . = ALIGN(4);
    _edata = .;
  } > RAM AT > FLASH
  .bss (NOLOAD) :
  {
    _sbss = .;
    *(.bss*)
    *(COMMON)
    . = ALIGN(4);
    _ebss = .;
  } > RAM
  .stack (NOLOAD) :
  {
    . = ALIGN(8);
    . = . + STACK_SIZE;
    _estack = .;
  } > RAM
}
