"""The two rails: roughness spectra, their sampling, and isolated defect shapes. May import io."""
