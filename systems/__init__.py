"""The Drake layer of ncds-drake (imported as ``ncds_drake.systems``).

This is the only package that imports pydrake. Its LeafSystems take a
:class:`ncds_drake.skill.Skill`, never raw networks. The velocity-field, modulation,
end-effector and impedance-controller systems arrive with the Drake issue.
"""
