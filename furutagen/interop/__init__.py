"""Interop with the tools users already work in: an FMI 2.0 FMU (`furutagen.interop.fmu`).

May import: every layer up to `codegen` (`core`, `model`, `sim`, `analysis`, `control`,
`identify`, `codegen`).
"""
