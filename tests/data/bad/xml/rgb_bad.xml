<!-- expect: rgb value '1, 2'; expected 3 numbers -->
<scene version="3.0.0">
<sensor type="perspective">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,0,-5" target="0,0,0" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="4"/></film>
</sensor>
<bsdf type="diffuse" id="m"><rgb name="reflectance" value="1, 2"/></bsdf>
<shape type="rectangle"><emitter type="area"/></shape>
</scene>
