<?xml version="1.0"?>
<!-- Lets Drake's PackageMap resolve package://ncds_drake_models/... to this folder:
     parser.package_map().AddPackageXml("<repo>/models/package.xml"). -->
<package format="2">
  <name>ncds_drake_models</name>
  <version>0.1.0</version>
  <description>
    Robot and scene assets bundled with ncds-drake: a Franka Emika Panda (arm and hand)
    with primitive geometry, a table and simple obstacles. Nothing here is downloaded.
  </description>
  <maintainer email="ncds-drake@example.invalid">ncds-drake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
