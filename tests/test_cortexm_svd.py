"""Every peripheral base, register offset and bit field that firmware/port/cortexm uses, checked
against ST's SVD files (STM32F40x.svd and STM32F072x.svd of the PyPI package cmsis-svd 0.4).

The values are the compiler's: a small C program includes gear_stm32_regs.h (and gear_cm_regs.h)
for each board and prints every macro, so what is checked is what the firmware compiles. Every
macro those headers define for a board must be in the table below (a new register name without a
check fails the test); the few facts the SVD files do not describe are listed with the manual that
gives them. The .c files of the port may not write registers with bare numbers (they must use the
checked names).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from functools import cache
from pathlib import Path

import pytest
from conftest import ROOT

PORT = ROOT / "firmware/port/cortexm"
HEADERS = (PORT / "gear_stm32_regs.h", PORT / "gear_cm_regs.h")
BOARDS = {"STM32F405": "STM32F40x.svd", "STM32F072": "STM32F072x.svd"}
# the firmware's peripheral names -> the SVD's, per board
PERIPHERAL = {
    "STM32F405": {"CAN": "CAN1", "FLASH": "FLASH"},
    "STM32F072": {"CAN": "CAN", "FLASH": "Flash"},
}

# ---------------------------------------------------------------------------------- the table
# Each macro: (kind, peripheral, register, field(s)). kind:
#   base   the peripheral's base address
#   reg    a register's address (base + offset); parameterised ones are evaluated at the args below
#   bits   the value is exactly the union of the named fields (a flag or a mask)
#   value  a value placed in its field (only bits of that field; may be 0)
#   shift  the field's bit offset
#   fits   an unshifted value that fits the field's width
# A field name also matches the SVD's split form (PLLM -> PLLM0..PLLM5); "A|B" accepts either name.
T = {
    "CAN1_BASE": ("base", "CAN", None, None),
    "CAN_MCR(CAN1_BASE)": ("reg", "CAN", "MCR", None),
    "CAN_MSR(CAN1_BASE)": ("reg", "CAN", "MSR", None),
    "CAN_TSR(CAN1_BASE)": ("reg", "CAN", "TSR", None),
    "CAN_RF0R(CAN1_BASE)": ("reg", "CAN", "RF0R", None),
    "CAN_IER(CAN1_BASE)": ("reg", "CAN", "IER", None),
    "CAN_ESR(CAN1_BASE)": ("reg", "CAN", "ESR", None),
    "CAN_BTR(CAN1_BASE)": ("reg", "CAN", "BTR", None),
    **{f"CAN_TIR(CAN1_BASE, {m})": ("reg", "CAN", f"TI{m}R", None) for m in range(3)},
    **{f"CAN_TDTR(CAN1_BASE, {m})": ("reg", "CAN", f"TDT{m}R", None) for m in range(3)},
    **{f"CAN_TDLR(CAN1_BASE, {m})": ("reg", "CAN", f"TDL{m}R", None) for m in range(3)},
    **{f"CAN_TDHR(CAN1_BASE, {m})": ("reg", "CAN", f"TDH{m}R", None) for m in range(3)},
    "CAN_RI0R(CAN1_BASE)": ("reg", "CAN", "RI0R", None),
    "CAN_RDT0R(CAN1_BASE)": ("reg", "CAN", "RDT0R", None),
    "CAN_RDL0R(CAN1_BASE)": ("reg", "CAN", "RDL0R", None),
    "CAN_RDH0R(CAN1_BASE)": ("reg", "CAN", "RDH0R", None),
    "CAN_FMR(CAN1_BASE)": ("reg", "CAN", "FMR", None),
    "CAN_FM1R(CAN1_BASE)": ("reg", "CAN", "FM1R", None),
    "CAN_FS1R(CAN1_BASE)": ("reg", "CAN", "FS1R", None),
    "CAN_FFA1R(CAN1_BASE)": ("reg", "CAN", "FFA1R", None),
    "CAN_FA1R(CAN1_BASE)": ("reg", "CAN", "FA1R", None),
    **{f"CAN_FR1(CAN1_BASE, {n})": ("reg", "CAN", f"F{n}R1", None) for n in range(14)},
    **{f"CAN_FR2(CAN1_BASE, {n})": ("reg", "CAN", f"F{n}R2", None) for n in range(14)},
    "CAN_MCR_INRQ": ("bits", "CAN", "MCR", "INRQ"),
    "CAN_MCR_SLEEP": ("bits", "CAN", "MCR", "SLEEP"),
    "CAN_MCR_TXFP": ("bits", "CAN", "MCR", "TXFP"),
    "CAN_MCR_RFLM": ("bits", "CAN", "MCR", "RFLM"),
    "CAN_MCR_ABOM": ("bits", "CAN", "MCR", "ABOM"),
    "CAN_MCR_RESET": ("bits", "CAN", "MCR", "RESET"),
    "CAN_MSR_INAK": ("bits", "CAN", "MSR", "INAK"),
    "CAN_MSR_SLAK": ("bits", "CAN", "MSR", "SLAK"),
    "CAN_MSR_ERRI": ("bits", "CAN", "MSR", "ERRI"),
    "CAN_TSR_CODE_SHIFT": ("shift", "CAN", "TSR", "CODE"),
    "CAN_TSR_CODE_MASK": ("bits", "CAN", "TSR", "CODE"),
    "CAN_TSR_TME_MASK": ("bits", "CAN", "TSR", "TME0 TME1 TME2"),
    "CAN_RF0R_FMP0_MASK": ("bits", "CAN", "RF0R", "FMP0"),
    "CAN_RF0R_FOVR0": ("bits", "CAN", "RF0R", "FOVR0"),
    "CAN_RF0R_RFOM0": ("bits", "CAN", "RF0R", "RFOM0"),
    "CAN_IER_FMPIE0": ("bits", "CAN", "IER", "FMPIE0"),
    "CAN_IER_FOVIE0": ("bits", "CAN", "IER", "FOVIE0"),
    "CAN_IER_EWGIE": ("bits", "CAN", "IER", "EWGIE"),
    "CAN_IER_EPVIE": ("bits", "CAN", "IER", "EPVIE"),
    "CAN_IER_BOFIE": ("bits", "CAN", "IER", "BOFIE"),
    "CAN_IER_LECIE": ("bits", "CAN", "IER", "LECIE"),
    "CAN_IER_ERRIE": ("bits", "CAN", "IER", "ERRIE"),
    "CAN_ESR_EWGF": ("bits", "CAN", "ESR", "EWGF"),
    "CAN_ESR_EPVF": ("bits", "CAN", "ESR", "EPVF"),
    "CAN_ESR_BOFF": ("bits", "CAN", "ESR", "BOFF"),
    "CAN_ESR_LEC_SHIFT": ("shift", "CAN", "ESR", "LEC"),
    "CAN_ESR_LEC_MASK": ("bits", "CAN", "ESR", "LEC"),
    "CAN_ESR_LEC_SOFTWARE": ("fits", "CAN", "ESR", "LEC"),
    "CAN_BTR_BRP_SHIFT": ("shift", "CAN", "BTR", "BRP"),
    "CAN_BTR_TS1_SHIFT": ("shift", "CAN", "BTR", "TS1"),
    "CAN_BTR_TS2_SHIFT": ("shift", "CAN", "BTR", "TS2"),
    "CAN_BTR_SJW_SHIFT": ("shift", "CAN", "BTR", "SJW"),
    "CAN_BTR_LBKM": ("bits", "CAN", "BTR", "LBKM"),
    "CAN_BTR_SILM": ("bits", "CAN", "BTR", "SILM"),
    "CAN_TIR_TXRQ": ("bits", "CAN", "TI0R", "TXRQ"),
    "CAN_TIR_STID_SHIFT": ("shift", "CAN", "TI0R", "STID"),
    "CAN_TDTR_DLC_MASK": ("bits", "CAN", "TDT0R", "DLC"),
    "CAN_RIR_RTR": ("bits", "CAN", "RI0R", "RTR"),
    "CAN_RIR_IDE": ("bits", "CAN", "RI0R", "IDE"),
    "CAN_RIR_STID_SHIFT": ("shift", "CAN", "RI0R", "STID"),
    "CAN_RDTR_DLC_MASK": ("bits", "CAN", "RDT0R", "DLC"),
    "CAN_FMR_FINIT": ("bits", "CAN", "FMR", "FINIT"),
    # bank 0 in each of the four filter configuration registers
    "CAN_FILTER_BANK0": (
        "banks",
        "CAN",
        None,
        {"FM1R": "FBM0", "FS1R": "FSC0", "FFA1R": "FFA0", "FA1R": "FACT0"},
    ),
    "IWDG_BASE": ("base", "IWDG", None, None),
    "IWDG_KR": ("reg", "IWDG", "KR", None),
    "IWDG_PR": ("reg", "IWDG", "PR", None),
    "IWDG_RLR": ("reg", "IWDG", "RLR", None),
    "IWDG_SR": ("reg", "IWDG", "SR", None),
    "IWDG_KEY_RELOAD": ("fits", "IWDG", "KR", "KEY"),
    "IWDG_KEY_UNLOCK": ("fits", "IWDG", "KR", "KEY"),
    "IWDG_KEY_START": ("fits", "IWDG", "KR", "KEY"),
    "IWDG_PR_MAX": ("fits", "IWDG", "PR", "PR"),
    "IWDG_RLR_MAX": ("bits", "IWDG", "RLR", "RL"),
    "IWDG_SR_PVU_RVU": ("bits", "IWDG", "SR", "PVU RVU"),
    "RCC_BASE": ("base", "RCC", None, None),
    "RCC_CR": ("reg", "RCC", "CR", None),
    "RCC_CFGR": ("reg", "RCC", "CFGR", None),
    "RCC_APB1ENR": ("reg", "RCC", "APB1ENR", None),
    "RCC_CR_HSION": ("bits", "RCC", "CR", "HSION"),
    "RCC_CR_HSIRDY": ("bits", "RCC", "CR", "HSIRDY"),
    "RCC_CR_HSEON": ("bits", "RCC", "CR", "HSEON"),
    "RCC_CR_HSERDY": ("bits", "RCC", "CR", "HSERDY"),
    "RCC_CR_HSEBYP": ("bits", "RCC", "CR", "HSEBYP"),
    "RCC_CR_PLLON": ("bits", "RCC", "CR", "PLLON"),
    "RCC_CR_PLLRDY": ("bits", "RCC", "CR", "PLLRDY"),
    "RCC_CFGR_SW_MASK": ("bits", "RCC", "CFGR", "SW"),
    "RCC_CFGR_SW_HSI": ("value", "RCC", "CFGR", "SW"),
    "RCC_CFGR_SW_PLL": ("value", "RCC", "CFGR", "SW"),
    "RCC_CFGR_SWS_MASK": ("bits", "RCC", "CFGR", "SWS"),
    "RCC_CFGR_SWS_PLL": ("value", "RCC", "CFGR", "SWS"),
    "RCC_CFGR_HPRE_MASK": ("bits", "RCC", "CFGR", "HPRE"),
    "RCC_APB1ENR_CAN1EN": ("bits", "RCC", "APB1ENR", "CAN1EN|CANEN"),
    "RCC_APB1ENR_PWREN": ("bits", "RCC", "APB1ENR", "PWREN"),
    "FLASH_BASE_R": ("base", "FLASH", None, None),
    "FLASH_ACR": ("reg", "FLASH", "ACR", None),
    "FLASH_ACR_LATENCY_MASK": ("bits", "FLASH", "ACR", "LATENCY"),
    "GPIOB_BASE": ("base", "GPIOB", None, None),
    "GPIO_MODER(GPIOB_BASE)": ("reg", "GPIOB", "MODER", None),
    "GPIO_OSPEEDR(GPIOB_BASE)": ("reg", "GPIOB", "OSPEEDR", None),
    "GPIO_PUPDR(GPIOB_BASE)": ("reg", "GPIOB", "PUPDR", None),
    "GPIO_AFRH(GPIOB_BASE)": ("reg", "GPIOB", "AFRH", None),
    # the pin helpers at the pins the port uses (PB8, PB9), against each register they serve
    **{f"GPIO_2BIT_MASK({p})": ("bits", "GPIOB", "MODER OSPEEDR PUPDR", f"{{reg}}{p}") for p in (8, 9)},
    **{f"GPIO_2BIT({p}, GPIO_MODE_AF)": ("value", "GPIOB", "MODER", f"MODER{p}") for p in (8, 9)},
    **{f"GPIO_2BIT({p}, GPIO_SPEED_HIGH)": ("value", "GPIOB", "OSPEEDR", f"OSPEEDR{p}") for p in (8, 9)},
    **{f"GPIO_2BIT({p}, GPIO_PULL_UP)": ("value", "GPIOB", "PUPDR", f"PUPDR{p}") for p in (8, 9)},
    **{f"GPIO_AFRH_MASK({p})": ("bits", "GPIOB", "AFRH", f"AFRH{p}") for p in (8, 9)},
    **{f"GPIO_AFRH_AF({p}, 15)": ("value", "GPIOB", "AFRH", f"AFRH{p}") for p in (8, 9)},
    "GPIO_MODE_AF": ("fits", "GPIOB", "MODER", "MODER8"),
    "GPIO_SPEED_HIGH": ("fits", "GPIOB", "OSPEEDR", "OSPEEDR8"),
    "GPIO_PULL_UP": ("fits", "GPIOB", "PUPDR", "PUPDR8"),
    # the NVIC is in both SVD files (at different bases: the register names say where)
    "NVIC_ISER(0)": ("reg", "NVIC", "ISER0|ISER", None),
    "NVIC_ICER(0)": ("reg", "NVIC", "ICER0|ICER", None),
    "NVIC_ICPR(0)": ("reg", "NVIC", "ICPR0|ICPR", None),
    **{f"NVIC_IPR_WORD({n})": ("reg", "NVIC", f"IPR{n}", None) for n in range(8)},
}
T_F405 = {
    "RCC_PLLCFGR": ("reg", "RCC", "PLLCFGR", None),
    "RCC_AHB1ENR": ("reg", "RCC", "AHB1ENR", None),
    "RCC_PLLCFGR_PLLM_SHIFT": ("shift", "RCC", "PLLCFGR", "PLLM"),
    "RCC_PLLCFGR_PLLN_SHIFT": ("shift", "RCC", "PLLCFGR", "PLLN"),
    "RCC_PLLCFGR_PLLP_SHIFT": ("shift", "RCC", "PLLCFGR", "PLLP"),
    "RCC_PLLCFGR_PLLQ_SHIFT": ("shift", "RCC", "PLLCFGR", "PLLQ"),
    "RCC_PLLCFGR_FIELDS_MASK": ("bits", "RCC", "PLLCFGR", "PLLM PLLN PLLP PLLSRC PLLQ"),
    "RCC_PLLCFGR_PLLSRC_HSE": ("bits", "RCC", "PLLCFGR", "PLLSRC"),
    "RCC_CFGR_PPRE1_MASK": ("bits", "RCC", "CFGR", "PPRE1"),
    "RCC_CFGR_PPRE2_MASK": ("bits", "RCC", "CFGR", "PPRE2"),
    "RCC_CFGR_PPRE1_DIV4": ("value", "RCC", "CFGR", "PPRE1"),
    "RCC_CFGR_PPRE2_DIV2": ("value", "RCC", "CFGR", "PPRE2"),
    "RCC_AHB1ENR_GPIOBEN": ("bits", "RCC", "AHB1ENR", "GPIOBEN"),
    "PWR_BASE": ("base", "PWR", None, None),
    "PWR_CR": ("reg", "PWR", "CR", None),
    "PWR_CR_VOS": ("manual", "PWR", "CR", "RM0090 5.4.1 PWR_CR: VOS, bit 14 (STM32F40x.svd omits it)"),
    "FLASH_ACR_PRFTEN": ("bits", "FLASH", "ACR", "PRFTEN"),
    "FLASH_ACR_ICEN": ("bits", "FLASH", "ACR", "ICEN"),
    "FLASH_ACR_DCEN": ("bits", "FLASH", "ACR", "DCEN"),
}
T_F072 = {
    "RCC_AHBENR": ("reg", "RCC", "AHBENR", None),
    "RCC_CFGR2": ("reg", "RCC", "CFGR2", None),
    "RCC_CFGR_PPRE_MASK": ("bits", "RCC", "CFGR", "PPRE"),
    "RCC_CFGR_PLLSRC_MASK": ("bits", "RCC", "CFGR", "PLLSRC"),
    "RCC_CFGR_PLLSRC_HSI_DIV2": ("value", "RCC", "CFGR", "PLLSRC"),
    "RCC_CFGR_PLLSRC_HSE_PREDIV": ("value", "RCC", "CFGR", "PLLSRC"),
    "RCC_CFGR_PLLMUL_SHIFT": ("shift", "RCC", "CFGR", "PLLMUL"),
    "RCC_CFGR_PLLMUL_MASK": ("bits", "RCC", "CFGR", "PLLMUL"),
    "RCC_CFGR2_PREDIV_MASK": ("bits", "RCC", "CFGR2", "PREDIV"),
    "RCC_AHBENR_GPIOBEN": ("bits", "RCC", "AHBENR", "IOPBEN"),
    "FLASH_ACR_PRFTBE": ("bits", "FLASH", "ACR", "PRFTBE"),
}
# Not in ST's SVD files (cmsis-svd 0.4 describes no SCB and no SysTick): the ARM architecture
# manuals' addresses and bits (DDI 0403 B3.2.2 / B3.3.2, DDI 0419 the same on ARMv6-M).
ARM_CORE = {
    "SYST_CSR": 0xE000E010, "SYST_RVR": 0xE000E014, "SYST_CVR": 0xE000E018,
    "SYST_CSR_ENABLE": 1 << 0, "SYST_CSR_TICKINT": 1 << 1, "SYST_CSR_CLKSOURCE": 1 << 2,
    "SYST_CSR_COUNTFLAG": 1 << 16, "SYST_RVR_MAX": 0x00FFFFFF,
    "SCB_ICSR": 0xE000ED04, "SCB_VTOR": 0xE000ED08, "SCB_AIRCR": 0xE000ED0C, "SCB_SHPR3": 0xE000ED20,
    "SCB_CPACR": 0xE000ED88, "SCB_ICSR_PENDSTSET": 1 << 26, "SCB_AIRCR_VECTKEY": 0x05FA << 16,
    "SCB_AIRCR_SYSRESETREQ": 1 << 2, "SCB_SHPR3_PRI15_SHIFT": 24, "SCB_SHPR3_PRI15_MASK": 0xFF << 24,
    "SCB_CPACR_CP10_CP11_FULL": 0xF << 20, "SCB_PRIO_LOWEST": 0xFF,
}  # fmt: skip
# Names that are not registers or fields: include guards, the access macro and the wait helper,
# and facts of a layout the SVD does not model.
NOT_REGISTERS = {
    "GEAR_STM32_REGS_H", "GEAR_CM_REGS_H", "GEAR_REG32", "GEAR_WAIT_LOOPS",
    # RM0090 32.7.4 Figure 342: the 16-bit filter format (STID at bits 15..5); the SVD describes the
    # filter registers as 32 single bits FB0..FB31
    "CAN_FILTER16_STID_SHIFT",
}  # fmt: skip


# ---------------------------------------------------------------------------------- machinery


@cache
def _svd(board: str):  # noqa: ANN202 - cmsis_svd's device type
    try:
        from cmsis_svd.parser import SVDParser
    except ImportError:
        pytest.fail("the PyPI package cmsis-svd 0.4 is not installed (pyproject's test extra: ./gear setup)")
    return SVDParser.for_packaged_svd("STMicro", BOARDS[board]).get_device()


def _peripheral(board: str, name: str):  # noqa: ANN202
    svd_name = PERIPHERAL[board].get(name, name)
    for p in _svd(board).peripherals:
        if p.name == svd_name:
            return p
    raise AssertionError(f"{BOARDS[board]} has no peripheral {svd_name}")


def _register(board: str, per: str, names: str):  # noqa: ANN202
    p = _peripheral(board, per)
    for name in names.split("|"):
        for r in p.registers:
            if r.name in (name, f"{per}_{name}"):
                return r
    raise AssertionError(f"{BOARDS[board]}: {p.name} has no register {names}")


def _field_mask(board: str, per: str, reg: str, fields: str) -> int:
    """The union of the named fields' bit masks; a name also matches its split form (PLLM0..)."""
    r = _register(board, per, reg)
    mask = 0
    for want in fields.split():
        alts = want.split("|")
        hit = [f for f in r.fields if f.name in alts or any(re.fullmatch(rf"{a}\d+", f.name) for a in alts)]
        assert hit, f"{BOARDS[board]}: {r.name} has no field {want} (fields: {[f.name for f in r.fields]})"
        for f in hit:
            mask |= ((1 << f.bit_width) - 1) << f.bit_offset
    return mask


@cache
def _macros(board: str) -> tuple[dict[str, int], set[str]]:
    """The table's expressions as the compiler sees them for board, and the names of every macro the
    two headers define for it."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.fail("no host C compiler (Debian: build-essential)")
    table = T | (T_F405 if board == "STM32F405" else T_F072)
    exprs = [*table, *ARM_CORE]
    lines = ["#include <stdint.h>", "#include <stdio.h>", '#include "gear_stm32_regs.h"', "int main(void) {"]
    for e in exprs:
        kind = table.get(e, ("core",))[0]
        is_reg = kind == "reg" or (kind == "core" and "GEAR_REG32" in _definition(e))
        v = f"(unsigned long long)(uintptr_t)&({e})" if is_reg else f"(unsigned long long)({e})"
        lines.append(f'    printf("%s\\t%llu\\n", "{e}", {v});')
    lines.append("    return 0;\n}\n")
    work = Path(ROOT / "build" / "svd_check")
    work.mkdir(parents=True, exist_ok=True)
    src = work / f"macros_{board}.c"
    src.write_text("\n".join(lines))
    exe = work / f"macros_{board}"
    flags = [f"-DGEAR_BOARD_{board}=1", f"-I{PORT}", "-std=c11", "-w"]
    subprocess.run([cc, *flags, str(src), "-o", str(exe)], check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    values = {k: int(v) for k, v in (line.split("\t") for line in out.splitlines())}
    defined = subprocess.run(
        [cc, *flags, "-E", "-dM", str(src)], check=True, capture_output=True, text=True
    ).stdout
    ours = {n for h in HEADERS for n in re.findall(r"#define (\w+)", h.read_text())}
    names = {m for m in re.findall(r"#define (\w+)", defined)} & ours
    return values, names


def _definition(name: str) -> str:
    base = name.split("(")[0]
    for h in HEADERS:
        m = re.search(rf"#define {base}\b(.*)", h.read_text())
        if m:
            return m.group(1)
    return ""


def _check(board: str, expr: str, spec: tuple, value: int) -> None:
    kind, per, reg, field = spec
    where = f"{board} {expr} = {value:#x}"
    if kind == "base":
        assert value == _peripheral(board, per).base_address, (
            f"{where}: SVD base {_peripheral(board, per).base_address:#x}"
        )
    elif kind == "reg":
        r = _register(board, per, reg)
        want = _peripheral(board, per).base_address + r.address_offset
        assert value == want, f"{where}: SVD {r.name} at {want:#x}"
    elif kind == "bits":
        for r in reg.split():
            mask = _field_mask(board, per, r, field.format(reg=r))
            assert value == mask, f"{where}: SVD {r}.{field.format(reg=r)} = {mask:#x}"
    elif kind == "value":
        mask = _field_mask(board, per, reg, field)
        assert value & ~mask == 0, f"{where}: outside {reg}.{field} ({mask:#x})"
    elif kind == "shift":
        mask = _field_mask(board, per, reg, field)
        assert mask and value == (mask & -mask).bit_length() - 1, (
            f"{where}: {reg}.{field} starts at bit {(mask & -mask).bit_length() - 1}"
        )
    elif kind == "fits":
        mask = _field_mask(board, per, reg, field)
        width = bin(mask).count("1")
        assert 0 <= value < (1 << width), f"{where}: does not fit the {width}-bit {reg}.{field}"
    elif kind == "banks":
        for r, f in field.items():
            assert value == _field_mask(board, per, r, f), f"{where}: SVD {r}.{f}"
    elif kind == "manual":
        # a bit the SVD omits: it must at least lie outside every field the SVD does describe
        r = _register(board, per, reg)
        described = 0
        for f in r.fields:
            described |= ((1 << f.bit_width) - 1) << f.bit_offset
        assert value and value & described == 0, f"{where}: overlaps described fields of {r.name}"
    else:
        raise AssertionError(kind)


# ---------------------------------------------------------------------------------- the tests


@pytest.mark.parametrize("board", sorted(BOARDS))
def test_every_register_name_is_checked_against_the_svd(board: str) -> None:
    values, names = _macros(board)
    table = T | (T_F405 if board == "STM32F405" else T_F072)
    covered = {e.split("(")[0] for e in table} | set(ARM_CORE) | NOT_REGISTERS
    missing = sorted(names - covered)
    assert not missing, f"{board}: macros with no check in tests/test_cortexm_svd.py: {missing}"
    for expr, spec in table.items():
        _check(board, expr, spec, values[expr])
    for name, want in ARM_CORE.items():
        assert values[name] == want, f"{board} {name} = {values[name]:#x}, ARM ARM {want:#x}"


def test_the_checks_can_fail() -> None:
    """The checker refuses the defects found before: the F405 LATENCY mask 0xF (the field is 3 bits),
    a wrong base, an IER bit off by one, a shift that is not the field's."""
    with pytest.raises(AssertionError, match="LATENCY"):
        _check("STM32F405", "FLASH_ACR_LATENCY_MASK", T["FLASH_ACR_LATENCY_MASK"], 0xF)
    with pytest.raises(AssertionError, match="SVD base"):
        _check("STM32F072", "GPIOB_BASE", T["GPIOB_BASE"], 0x40020400)  # the F405's GPIOB
    with pytest.raises(AssertionError, match="EWGIE"):
        _check("STM32F405", "CAN_IER_EWGIE", T["CAN_IER_EWGIE"], 1 << 9)
    with pytest.raises(AssertionError, match="starts at bit"):
        _check("STM32F072", "RCC_CFGR_PLLMUL_SHIFT", T_F072["RCC_CFGR_PLLMUL_SHIFT"], 17)
    with pytest.raises(AssertionError, match="overlaps"):
        _check("STM32F405", "PWR_CR_VOS", T_F405["PWR_CR_VOS"], 1 << 8)  # DBP


REG_WRITE = re.compile(r"\b(CAN|RCC|GPIO|FLASH|PWR|IWDG|SCB|SYST|NVIC)_\w+\b.*?(\||&|\^)?=(?!=)")
BARE = re.compile(r"\b(0x[0-9A-Fa-f]+|\d+)u?\s*<<|\b0x[0-9A-Fa-f]{2,}u?\b")


def test_port_sources_write_registers_by_name() -> None:
    """No register write in the port's .c files uses a bare bit pattern (shifted literals or hex
    masks): every bit must be one of the names checked above."""
    offenders = []
    for src in sorted(PORT.glob("gear_*.c")):
        for n, line in enumerate(src.read_text().splitlines(), 1):
            code = line.split("/*")[0].split("//")[0]
            if REG_WRITE.search(code) and BARE.search(code):
                offenders.append(f"{src.name}:{n}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
