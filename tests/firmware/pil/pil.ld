/* Processor-in-the-loop image for QEMU's mps2-an500 (Cortex-M7): code + vector table at 0
 * (newlib's default 0x8000 leaves QEMU without a vector table: it locks up), data in SRAM. */
ENTRY(pil_reset)
MEMORY {
  CODE (rx) : ORIGIN = 0x00000000, LENGTH = 4M
  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
SECTIONS {
  .text : {
    KEEP(*(.vectors))
    *(.text*) *(.rodata*)
    . = ALIGN(4);
  } > CODE
  .ARM.exidx : { *(.ARM.exidx*) } > CODE
  _sidata = LOADADDR(.data);
  .data : { _sdata = .; *(.data*); . = ALIGN(4); _edata = .; } > RAM AT > CODE
  .bss (NOLOAD) : { _sbss = .; *(.bss*) *(COMMON); . = ALIGN(4); _ebss = .; } > RAM
  _end = .; end = .;
  _estack = ORIGIN(RAM) + LENGTH(RAM);
}
