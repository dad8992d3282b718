"""rt: deployment to the rig (C code generation, real-time loop, rig protocol).

Empty until the deployment issue lands; see ARCHITECTURE.md.
"""
