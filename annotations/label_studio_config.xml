<View>
  <!-- RowDetr's labeling config for Label Studio (print it with `rowdetr ls-config`): one open polyline per
       crop row. Keep the names "row" and "image" and the label "row" to round-trip with RowDetr exactly. -->
  <Image name="image" value="$image" zoom="true"/>
  <VectorLabels name="row" toName="image" closable="false" strokeWidth="3">
    <Label value="row" background="#00cc00"/>
  </VectorLabels>
</View>
